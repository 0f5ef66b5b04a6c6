//! What the episode loop needs, derived once from the validated config and the process identity
//! (actor id, incarnation, seeds).

use std::path::Path;
use std::time::Duration;

use erher_common::TaskId;
use erher_common::config::Config;
use erher_common::normalizer::NormClip;
use erher_common::policy::MlpShape;
use erher_common::seed::splitmix64;

use super::RunError;
use crate::rollout::Explore;

/// Everything the episode loop needs, derived from the config and the process identity.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorSetup {
    pub task: TaskId,
    pub actor_id: u32,
    pub incarnation: u64,
    /// Seed of the env/exploration RNG: [`actor_seed`]`(cfg.seed, actor_id, incarnation)`.
    pub rng_seed: u64,
    /// Actor network shape; must match the learner's weights.
    pub shape: MlpShape,
    pub clip: NormClip,
    pub max_u: f32,
    pub explore: Explore,
    /// The run seed (evaluation episodes reset with [`erher_common::eval::eval_seed`] of it).
    pub run_seed: u64,
    /// Upper bound of the final flush at shutdown.
    pub send_timeout: Duration,
    pub max_episodes: Option<u64>,
    /// Training episodes per weights version before waiting for newer weights (0 = no limit).
    pub max_episodes_per_version: u32,
    /// Training episodes it may hold beyond one version's share (see [`erher_common::quota`]).
    pub lead_episodes: u32,
    /// The run whose learner (the owner of its run-id lock, see [`erher_common::owner`]) this
    /// actor follows; `None` follows any (tests over the in-process transport).
    pub run_id: Option<String>,
}

impl ActorSetup {
    pub fn from_config(cfg: &Config, actor_id: u32, incarnation: u64, max_episodes: Option<u64>) -> Self {
        let d = &cfg.ddpg;
        ActorSetup {
            task: cfg.task,
            actor_id,
            incarnation,
            rng_seed: actor_seed(cfg.seed, actor_id, incarnation),
            shape: cfg.actor_shape(),
            clip: cfg.norm_clip(),
            max_u: d.max_u as f32,
            explore: Explore { random_eps: cfg.train.random_eps, noise_eps: cfg.train.noise_eps, max_u: d.max_u },
            run_seed: cfg.seed,
            send_timeout: Duration::from_millis(cfg.actors.send_timeout_ms),
            max_episodes,
            max_episodes_per_version: cfg.max_episodes_per_version(),
            lead_episodes: cfg.actors.lead_episodes,
            run_id: None,
        }
    }
}

/// The RNG seed of an actor: a SplitMix64 chain over the run seed, the actor id and the
/// incarnation, so actors and restarts of one run never share a stream.
pub fn actor_seed(seed: u64, actor_id: u32, incarnation: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(seed) ^ u64::from(actor_id)) ^ incarnation)
}

/// This process's incarnation: its start in Unix ms (high 44 bits) and 20 random bits from the OS.
pub fn draw_incarnation() -> Result<u64, RunError> {
    use rand::TryRngCore as _;
    let random = rand::rngs::OsRng.try_next_u64().map_err(|e| RunError::Entropy(e.to_string()))?;
    let ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64);
    // The start time first, so the learner can tell which of two processes of an actor id is the
    // newer one (see `erher_common::transport::seq`); 20 random bits keep them unique.
    Ok((ms << 20) | (random & 0xF_FFFF))
}

/// Loads and validates the config file; errors name the file and key.
pub fn load_config(path: &Path) -> Result<Config, RunError> {
    let cfg = Config::from_toml_file(path).map_err(RunError::ConfigLoad)?;
    cfg.validate().map_err(|error| RunError::ConfigInvalid { path: path.to_path_buf(), error })?;
    Ok(cfg)
}
