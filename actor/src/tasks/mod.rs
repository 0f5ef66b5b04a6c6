//! The five gymnasium-robotics 1.4.2 tasks over MuJoCo: model loading (once per task and
//! process), the assets directory lookup, and the env factory.
//!
//! - [`fetch`]: FetchReach/Push/PickAndPlace/Slide (v4), one implementation;
//! - [`hand`]: HandReach (v3).

pub mod fetch;
pub mod hand;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use erher_common::TaskId;

use crate::env::{EnvError, GoalEnv};
use crate::mujoco::Model;

pub use fetch::{FetchConfig, FetchEnv, FetchSetup};
pub use hand::{HandEnv, HandSetup};

/// Physics substeps per env step.
pub const N_SUBSTEPS: usize = 20;

/// Environment variable naming the assets directory.
pub const ASSETS_ENV: &str = "ERHER_ASSETS";

/// The assets directory: `$ERHER_ASSETS` if set (and non-empty), else `<workspace>/.deps/assets`.
///
/// Errors with [`EnvError::AssetsMissing`] (pointing to `deploy/setup.sh`) if it does not exist.
pub fn find_assets_dir() -> Result<PathBuf, EnvError> {
    assets_dir_from(std::env::var_os(ASSETS_ENV).filter(|v| !v.is_empty()).map(PathBuf::from))
}

/// [`find_assets_dir`] with the environment variable's value passed in.
pub fn assets_dir_from(env_value: Option<PathBuf>) -> Result<PathBuf, EnvError> {
    let dir = env_value.unwrap_or_else(default_assets_dir);
    // A folder without the gymnasium-robotics layout is as missing as no folder.
    let looks_right = dir.join("fetch").join("reach.xml").is_file() && dir.join("hand").is_dir();
    if looks_right { Ok(dir) } else { Err(EnvError::AssetsMissing(dir)) }
}

/// `<workspace>/.deps/assets`, where `deploy/setup.sh` installs the assets.
pub fn default_assets_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(".deps").join("assets")
}

/// Loads the task's XML from `assets_dir` with `mj_loadXML` and prepares it for sharing.
///
/// For the Fetch tasks this applies the only model mutation, the mocap weld `eq_data` reset
/// (tasks.md §4.3 step 2), before the model is wrapped in an `Arc`. Load once per task and
/// process (mesh processing makes a Fetch load take ~0.1 s) and share the result between envs.
pub fn load_model(task: TaskId, assets_dir: &Path) -> Result<Arc<Model>, EnvError> {
    if !assets_dir.is_dir() {
        return Err(EnvError::AssetsMissing(assets_dir.to_path_buf()));
    }
    let mut model = Model::load(&assets_dir.join(task.spec().xml))?;
    if task.is_fetch() {
        model.reset_mocap_welds();
    }
    Ok(Arc::new(model))
}

/// Builds one env of `task` over a shared model from [`load_model`] (runs the task's
/// `env_setup`; no goal is sampled until the first reset).
pub fn make_env(task: TaskId, model: Arc<Model>) -> Result<Box<dyn GoalEnv + Send>, EnvError> {
    Ok(match task {
        TaskId::HandReach => Box::new(HandEnv::new(model)?),
        _ => Box::new(FetchEnv::new(task, model)?),
    })
}

/// Checks the dimensions an env derives from its model against the task spec.
fn check_dims(task: TaskId, obs_dim: usize, goal_dim: usize, act_dim: usize) -> Result<(), EnvError> {
    let s = task.spec();
    if (obs_dim, goal_dim, act_dim) != (s.obs_dim, s.goal_dim, s.act_dim) {
        return Err(EnvError::Model(format!(
            "{task}: model gives obs/goal/action dims {obs_dim}/{goal_dim}/{act_dim}, expected {}/{}/{}",
            s.obs_dim, s.goal_dim, s.act_dim
        )));
    }
    Ok(())
}

/// `M·v` for a row-major 3 × n matrix.
fn dot_rows(m: &[f64], v: &[f64]) -> [f64; 3] {
    let n = v.len();
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        *o = m[k * n..(k + 1) * n].iter().zip(v).map(|(a, b)| a * b).sum();
    }
    out
}

/// gymnasium-robotics' `rotations.mat2euler` of a row-major 3 × 3 matrix.
pub fn mat2euler(m: &[f64]) -> [f64; 3] {
    const EPS4: f64 = 4.0 * f64::EPSILON;
    let cy = (m[8] * m[8] + m[5] * m[5]).sqrt();
    if cy > EPS4 {
        [-m[5].atan2(m[8]), -(-m[2]).atan2(cy), -m[1].atan2(m[0])]
    } else {
        [0.0, -(-m[2]).atan2(cy), -(-m[3]).atan2(m[4])]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn mat2euler_of_identity_and_yaw() {
        assert_eq!(mat2euler(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]), [0.0, 0.0, 0.0]);
        let (s, c) = 0.3f64.sin_cos();
        // Rz(0.3), row-major.
        let e = mat2euler(&[c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]);
        assert!((e[2] - 0.3).abs() < 1e-15 && e[0] == 0.0, "{e:?}");
        // Gimbal lock: rotation of 90° about y.
        let e = mat2euler(&[0.0, 0.0, 1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0]);
        assert_eq!(e[0], 0.0);
        assert!((e[1] - std::f64::consts::FRAC_PI_2).abs() < 1e-15, "{e:?}");
    }

    #[test]
    fn dot_rows_is_a_matrix_vector_product() {
        let m = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(dot_rows(&m, &[1.0, 1.0]), [3.0, 7.0, 11.0]);
    }

    #[test]
    fn missing_assets_dir_is_named() {
        let e = assets_dir_from(Some(PathBuf::from("/no/such/assets"))).unwrap_err().to_string();
        assert!(e.contains("/no/such/assets") && e.contains("deploy/setup.sh"), "{e}");
        let e = load_model(TaskId::FetchReach, Path::new("/no/such/assets")).unwrap_err().to_string();
        assert!(e.contains("/no/such/assets"), "{e}");
    }
}
