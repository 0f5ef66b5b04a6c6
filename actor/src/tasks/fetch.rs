//! The four Fetch tasks (Reach, Push, PickAndPlace, Slide) of gymnasium-robotics 1.4.2 (v4), one
//! implementation with per-task constants (tasks.md §4).
//!
//! Quirks kept on purpose: the setup constants lag qpos by one substep (no `mj_forward` after the
//! setup steps), PickAndPlace has no `mj_forward` after the substeps (stale kinematics in the
//! observation and in the next `set_action`), and the mocap quaternion is an unnormalised sum.

use std::sync::Arc;

use erher_common::TaskId;
use erher_common::goal;
use rand::Rng;

use super::{N_SUBSTEPS, check_dims, dot_rows, mat2euler};
use crate::env::{EnvError, GoalEnv, GoalObs, StepOutcome};
use crate::mujoco::{Data, EQ_WELD, Model, NEQDATA};

/// Per-task constants of the Fetch family (tasks.md §4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FetchConfig {
    pub task: TaskId,
    pub has_object: bool,
    pub block_gripper: bool,
    pub gripper_extra_height: f64,
    pub target_in_the_air: bool,
    pub target_offset: [f64; 3],
    pub obj_range: f64,
    pub target_range: f64,
    pub distance_threshold: f64,
    /// Initial qpos of `robot0:slide0..2`.
    pub initial_slides: [f64; 3],
    /// Initial qpos of `object0:joint` (x, y, z, qw, qx, qy, qz), tasks with an object only.
    pub initial_object: Option<[f64; 7]>,
}

const OBJECT_QPOS: [f64; 7] = [1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0];

const REACH: FetchConfig = FetchConfig {
    task: TaskId::FetchReach,
    has_object: false,
    block_gripper: true,
    gripper_extra_height: 0.2,
    target_in_the_air: true,
    target_offset: [0.0; 3],
    obj_range: 0.15,
    target_range: 0.15,
    distance_threshold: 0.05,
    initial_slides: [0.4049, 0.48, 0.0],
    initial_object: None,
};
const PUSH: FetchConfig = FetchConfig {
    task: TaskId::FetchPush,
    has_object: true,
    block_gripper: true,
    gripper_extra_height: 0.0,
    target_in_the_air: false,
    target_offset: [0.0; 3],
    obj_range: 0.15,
    target_range: 0.15,
    distance_threshold: 0.05,
    initial_slides: [0.405, 0.48, 0.0],
    initial_object: Some(OBJECT_QPOS),
};
const PICK_AND_PLACE: FetchConfig = FetchConfig {
    task: TaskId::FetchPickAndPlace,
    has_object: true,
    block_gripper: false,
    gripper_extra_height: 0.2,
    target_in_the_air: true,
    target_offset: [0.0; 3],
    obj_range: 0.15,
    target_range: 0.15,
    distance_threshold: 0.05,
    initial_slides: [0.405, 0.48, 0.0],
    initial_object: Some(OBJECT_QPOS),
};
const SLIDE: FetchConfig = FetchConfig {
    task: TaskId::FetchSlide,
    has_object: true,
    block_gripper: true,
    gripper_extra_height: -0.02,
    target_in_the_air: false,
    target_offset: [0.4, 0.0, 0.0],
    obj_range: 0.1,
    target_range: 0.3,
    distance_threshold: 0.05,
    initial_slides: [0.05, 0.48, 0.0],
    initial_object: Some([1.7, 1.1, 0.41, 1.0, 0.0, 0.0, 0.0]),
};

impl FetchConfig {
    /// The constants of a Fetch task; `None` for HandReach.
    pub fn of(task: TaskId) -> Option<&'static FetchConfig> {
        match task {
            TaskId::FetchReach => Some(&REACH),
            TaskId::FetchPush => Some(&PUSH),
            TaskId::FetchPickAndPlace => Some(&PICK_AND_PLACE),
            TaskId::FetchSlide => Some(&SLIDE),
            TaskId::HandReach => None,
        }
    }
}

/// What `env_setup` leaves behind (tasks.md §4.3, §3): restored by every reset.
#[derive(Debug, Clone, PartialEq)]
pub struct FetchSetup {
    pub initial_gripper_xpos: [f64; 3],
    /// Object z after setup (tasks with an object).
    pub height_offset: Option<f64>,
    pub initial_qpos: Vec<f64>,
    pub initial_qvel: Vec<f64>,
    pub initial_time: f64,
}

/// One weld constraint as `reset_mocap2body_xpos` sees it.
#[derive(Debug, Clone, Copy)]
struct Weld {
    mocap: usize,
    body: usize,
}

/// One actuator as `ctrl_set_action` sees it.
#[derive(Debug, Clone, Copy)]
struct Actuator {
    /// `None` for `biastype == 0`, else `jnt_qposadr[trnid[0]]`.
    bias_qposadr: Option<usize>,
}

/// A Fetch env: one `mjData` over a shared model.
pub struct FetchEnv {
    cfg: &'static FetchConfig,
    data: Data,
    dt: f64,
    grip_site: usize,
    object_site: Option<usize>,
    object_qposadr: Option<usize>,
    /// qpos/dof addresses of the last two `robot*` joints: (r, l).
    finger_qposadr: [usize; 2],
    finger_dofadr: [usize; 2],
    /// qpos addresses of `robot0:l_gripper_finger_joint` and `robot0:r_gripper_finger_joint`.
    block_qposadr: [usize; 2],
    welds: Vec<Weld>,
    actuators: Vec<Actuator>,
    setup: FetchSetup,
    goal: [f64; 3],
    obs: GoalObs,
    jacp: Vec<f64>,
    jacr: Vec<f64>,
    steps: usize,
}

fn addr(v: i32, what: &str) -> Result<usize, EnvError> {
    usize::try_from(v).map_err(|_| EnvError::Model(format!("negative address for {what}")))
}

impl FetchEnv {
    /// Builds the env and runs `env_setup` (200 substeps). `model` must be the task's XML loaded
    /// with [`super::load_model`] (which resets the mocap welds before sharing the model).
    pub fn new(task: TaskId, model: Arc<Model>) -> Result<FetchEnv, EnvError> {
        let cfg = FetchConfig::of(task).ok_or_else(|| EnvError::Model(format!("{task} is not a Fetch task")))?;
        let m = &*model;
        let spec = task.spec();
        let obs_dim = if cfg.has_object { 25 } else { 10 };
        check_dims(task, obs_dim, 3, 4)?;

        let grip_site = m.site_id("robot0:grip")?;
        let (object_site, object_qposadr) = if cfg.has_object {
            let j = m.joint_id("object0:joint")?;
            (Some(m.site_id("object0")?), Some(addr(m.jnt_qposadr()[j], "object0:joint")?))
        } else {
            (None, None)
        };

        let robot: Vec<usize> =
            (0..m.njnt()).filter(|&j| m.joint_name(j).is_some_and(|n| n.starts_with("robot"))).collect();
        let [.., r, l] = robot[..] else {
            return Err(EnvError::Model(format!("{} has fewer than two robot joints", m.path().display())));
        };
        let finger_qposadr = [addr(m.jnt_qposadr()[r], "finger")?, addr(m.jnt_qposadr()[l], "finger")?];
        let finger_dofadr = [addr(m.jnt_dofadr()[r], "finger")?, addr(m.jnt_dofadr()[l], "finger")?];
        let jl = m.joint_id("robot0:l_gripper_finger_joint")?;
        let jr = m.joint_id("robot0:r_gripper_finger_joint")?;
        let block_qposadr = [addr(m.jnt_qposadr()[jl], "finger")?, addr(m.jnt_qposadr()[jr], "finger")?];

        let mut welds = Vec::new();
        for i in 0..m.neq() {
            if m.eq_type()[i] != EQ_WELD {
                continue;
            }
            if m.eq_data()[i * NEQDATA..i * NEQDATA + 7] != [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
                return Err(EnvError::Model(format!(
                    "{}: weld eq_data not reset; load the model with tasks::load_model",
                    m.path().display()
                )));
            }
            let (o1, o2) = (addr(m.eq_obj1id()[i], "eq_obj1id")?, addr(m.eq_obj2id()[i], "eq_obj2id")?);
            let mocap_of = |b: usize| m.body_mocapid().get(b).copied().unwrap_or(-1);
            let (mocap, body) = if mocap_of(o1) != -1 { (mocap_of(o1), o2) } else { (mocap_of(o2), o1) };
            let mocap = usize::try_from(mocap)
                .map_err(|_| EnvError::Model(format!("weld {i} of {} joins no mocap body", m.path().display())))?;
            welds.push(Weld { mocap, body });
        }
        if welds.is_empty() {
            return Err(EnvError::Model(format!("{} has no mocap weld", m.path().display())));
        }

        if m.nu() > 2 {
            return Err(EnvError::Model(format!(
                "{} has {} actuators, expected at most 2",
                m.path().display(),
                m.nu()
            )));
        }
        let mut actuators = Vec::with_capacity(m.nu());
        for i in 0..m.nu() {
            let bias_qposadr = if m.actuator_biastype()[i] == 0 {
                None
            } else {
                let j = addr(m.actuator_trnid()[2 * i], "actuator_trnid")?;
                let adr = m.jnt_qposadr().get(j).copied().ok_or_else(|| {
                    EnvError::Model(format!("actuator {i} of {} has no joint transmission", m.path().display()))
                })?;
                Some(addr(adr, "actuator joint")?)
            };
            actuators.push(Actuator { bias_qposadr });
        }

        let mut data = Data::new(model.clone())?;
        let dt = m.timestep() * N_SUBSTEPS as f64;

        // env_setup (tasks.md §4.3). The weld eq_data reset happened in load_model.
        for (name, v) in ["robot0:slide0", "robot0:slide1", "robot0:slide2"].iter().zip(cfg.initial_slides) {
            let a = addr(m.jnt_qposadr()[m.joint_id(name)?], name)?;
            data.qpos_mut()[a] = v;
        }
        if let (Some(a), Some(q)) = (object_qposadr, cfg.initial_object) {
            data.qpos_mut()[a..a + 7].copy_from_slice(&q);
        }
        data.forward();
        data.forward();
        let g = &data.site_xpos()[3 * grip_site..3 * grip_site + 3];
        let target = [-0.498 + g[0], 0.005 + g[1], (-0.431 + cfg.gripper_extra_height) + g[2]];
        let mocap_body = m.body_id("robot0:mocap")?;
        let mocap = usize::try_from(m.body_mocapid()[mocap_body])
            .map_err(|_| EnvError::Model(format!("robot0:mocap of {} is not a mocap body", m.path().display())))?;
        data.mocap_pos_mut()[3 * mocap..3 * mocap + 3].copy_from_slice(&target);
        data.mocap_quat_mut()[4 * mocap..4 * mocap + 4].copy_from_slice(&[1.0, 0.0, 1.0, 0.0]);
        for _ in 0..10 * N_SUBSTEPS {
            data.step();
        }
        let g = &data.site_xpos()[3 * grip_site..3 * grip_site + 3];
        let initial_gripper_xpos = [g[0], g[1], g[2]];
        let height_offset = object_site.map(|s| data.site_xpos()[3 * s + 2]);
        let setup = FetchSetup {
            initial_gripper_xpos,
            height_offset,
            initial_qpos: data.qpos().to_vec(),
            initial_qvel: data.qvel().to_vec(),
            initial_time: data.time(),
        };

        let nv = m.nv();
        Ok(FetchEnv {
            cfg,
            data,
            dt,
            grip_site,
            object_site,
            object_qposadr,
            finger_qposadr,
            finger_dofadr,
            block_qposadr,
            welds,
            actuators,
            goal: initial_gripper_xpos,
            setup,
            obs: GoalObs {
                observation: vec![0.0; obs_dim],
                achieved_goal: vec![0.0; spec.goal_dim],
                desired_goal: vec![0.0; spec.goal_dim],
            },
            jacp: vec![0.0; 3 * nv],
            jacr: vec![0.0; 3 * nv],
            steps: 0,
        })
    }

    /// The task's constants.
    pub fn config(&self) -> &'static FetchConfig {
        self.cfg
    }

    /// The state saved after `env_setup` and the goal-sampling constants.
    pub fn setup_constants(&self) -> &FetchSetup {
        &self.setup
    }

    /// Deterministic part of the reset (tasks.md §3 steps 1–4).
    fn reset_sim(&mut self, object_xy: Option<[f64; 2]>) {
        self.data.reset();
        self.data.set_time(self.setup.initial_time);
        self.data.qpos_mut().copy_from_slice(&self.setup.initial_qpos);
        self.data.qvel_mut().copy_from_slice(&self.setup.initial_qvel);
        if let (Some(a), Some(xy)) = (self.object_qposadr, object_xy) {
            self.data.qpos_mut()[a..a + 2].copy_from_slice(&xy);
        }
        self.data.forward();
        self.steps = 0;
    }

    fn set_action(&mut self, a: &[f64; 4]) {
        let pos_ctrl = [a[0] * 0.05, a[1] * 0.05, a[2] * 0.05];
        let grip = if self.cfg.block_gripper { [0.0, 0.0] } else { [a[3], a[3]] };
        for (i, act) in self.actuators.iter().enumerate() {
            let v = match act.bias_qposadr {
                None => grip[i],
                Some(adr) => self.data.qpos()[adr] + grip[i],
            };
            self.data.ctrl_mut()[i] = v;
        }
        for w in &self.welds {
            let xp = &self.data.xpos()[3 * w.body..3 * w.body + 3];
            let pos = [xp[0] + pos_ctrl[0], xp[1] + pos_ctrl[1], xp[2] + pos_ctrl[2]];
            let xq = &self.data.xquat()[4 * w.body..4 * w.body + 4];
            let quat = [xq[0] + 1.0, xq[1] + 0.0, xq[2] + 1.0, xq[3] + 0.0];
            self.data.mocap_pos_mut()[3 * w.mocap..3 * w.mocap + 3].copy_from_slice(&pos);
            self.data.mocap_quat_mut()[4 * w.mocap..4 * w.mocap + 4].copy_from_slice(&quat);
        }
    }

    /// `J·qvel·dt` for one site (linear and angular).
    fn site_vel(&mut self, site: usize) -> Result<([f64; 3], [f64; 3]), EnvError> {
        self.data.jac_site(site, &mut self.jacp, &mut self.jacr)?;
        let qvel = self.data.qvel();
        let p = dot_rows(&self.jacp, qvel);
        let r = dot_rows(&self.jacr, qvel);
        let dt = self.dt;
        Ok(([p[0] * dt, p[1] * dt, p[2] * dt], [r[0] * dt, r[1] * dt, r[2] * dt]))
    }

    /// Writes the observation (tasks.md §4.8) into the preallocated buffers.
    fn compute_obs(&mut self) -> Result<(), EnvError> {
        let gs = self.grip_site;
        let sx = self.data.site_xpos();
        let grip_pos = [sx[3 * gs], sx[3 * gs + 1], sx[3 * gs + 2]];
        let (grip_velp, _) = self.site_vel(gs)?;
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let [r, l] = self.finger_qposadr;
        let gripper_state = [qpos[r], qpos[l]];
        let [rd, ld] = self.finger_dofadr;
        let gripper_vel = [qvel[rd] * self.dt, qvel[ld] * self.dt];

        let o = &mut self.obs.observation;
        o[0..3].copy_from_slice(&grip_pos);
        if let Some(os) = self.object_site {
            let sx = self.data.site_xpos();
            let object_pos = [sx[3 * os], sx[3 * os + 1], sx[3 * os + 2]];
            let object_rot = mat2euler(&self.data.site_xmat()[9 * os..9 * os + 9]);
            let (mut object_velp, object_velr) = self.site_vel(os)?;
            let rel = [object_pos[0] - grip_pos[0], object_pos[1] - grip_pos[1], object_pos[2] - grip_pos[2]];
            for k in 0..3 {
                object_velp[k] -= grip_velp[k];
            }
            let o = &mut self.obs.observation;
            o[3..6].copy_from_slice(&object_pos);
            o[6..9].copy_from_slice(&rel);
            o[9..11].copy_from_slice(&gripper_state);
            o[11..14].copy_from_slice(&object_rot);
            o[14..17].copy_from_slice(&object_velp);
            o[17..20].copy_from_slice(&object_velr);
            o[20..23].copy_from_slice(&grip_velp);
            o[23..25].copy_from_slice(&gripper_vel);
            self.obs.achieved_goal.copy_from_slice(&object_pos);
        } else {
            o[3..5].copy_from_slice(&gripper_state);
            o[5..8].copy_from_slice(&grip_velp);
            o[8..10].copy_from_slice(&gripper_vel);
            self.obs.achieved_goal.copy_from_slice(&grip_pos);
        }
        self.obs.desired_goal.copy_from_slice(&self.goal);
        Ok(())
    }

    /// Object xy by rejection sampling (tasks.md §4.4).
    fn sample_object_xy(&self, rng: &mut dyn rand::RngCore) -> [f64; 2] {
        let g = self.setup.initial_gripper_xpos;
        let r = self.cfg.obj_range;
        let mut xy = [g[0], g[1]];
        while ((xy[0] - g[0]).powi(2) + (xy[1] - g[1]).powi(2)).sqrt() < 0.1 {
            xy = [g[0] + rng.random_range(-r..r), g[1] + rng.random_range(-r..r)];
        }
        xy
    }

    /// Goal sampling (tasks.md §4.5).
    fn sample_goal(&self, rng: &mut dyn rand::RngCore) -> [f64; 3] {
        let g = self.setup.initial_gripper_xpos;
        let tr = self.cfg.target_range;
        let mut goal = g.map(|x| x + rng.random_range(-tr..tr));
        if let Some(h) = self.setup.height_offset {
            for (x, off) in goal.iter_mut().zip(self.cfg.target_offset) {
                *x += off;
            }
            goal[2] = h;
            if self.cfg.target_in_the_air && rng.random::<f64>() < 0.5 {
                goal[2] += rng.random_range(0.0..0.45);
            }
        }
        goal
    }
}

impl GoalEnv for FetchEnv {
    fn task(&self) -> TaskId {
        self.cfg.task
    }

    fn reset(&mut self, rng: &mut dyn rand::RngCore) -> &GoalObs {
        let xy = self.cfg.has_object.then(|| self.sample_object_xy(rng));
        self.reset_sim(xy);
        self.goal = self.sample_goal(rng);
        if let Err(e) = self.compute_obs() {
            // Unreachable: the Jacobian buffers and site ids were validated at construction.
            tracing::error!("observation failed after reset: {e}");
        }
        &self.obs
    }

    /// `object_xy: None` keeps the object at its post-setup position.
    fn reset_to(&mut self, goal: &[f64], object_xy: Option<[f64; 2]>) -> Result<&GoalObs, EnvError> {
        let goal: [f64; 3] = goal.try_into().map_err(|_| EnvError::GoalShape { got: goal.len(), expected: 3 })?;
        self.reset_sim(object_xy);
        self.goal = goal;
        self.compute_obs()?;
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<StepOutcome, EnvError> {
        let a: [f64; 4] = action.try_into().map_err(|_| EnvError::ActionShape { got: action.len(), expected: 4 })?;
        let a = a.map(|x| x.clamp(-1.0, 1.0));
        self.set_action(&a);
        for _ in 0..N_SUBSTEPS {
            self.data.step();
        }
        if self.cfg.block_gripper {
            let [l, r] = self.block_qposadr;
            self.data.qpos_mut()[l] = 0.0;
            self.data.qpos_mut()[r] = 0.0;
            self.data.forward();
        }
        self.steps += 1;
        self.compute_obs()?;
        let thr = self.cfg.distance_threshold;
        Ok(StepOutcome {
            reward: goal::sparse_reward(&self.obs.achieved_goal, &self.goal, thr),
            is_success: goal::is_success(&self.obs.achieved_goal, &self.goal, thr),
            truncated: self.steps >= self.cfg.task.spec().max_episode_steps,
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
