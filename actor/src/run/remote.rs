//! An actor's rollouts sent to a learner on another host over Zenoh (`run --connect`), instead of
//! iceoryx2 on this one. Built with the `remote` feature only.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use erher_common::TaskId;
use erher_common::ledger::LedgerWriter;
use erher_common::transport::ipc::IpcConfig;
use erher_common::transport::zenoh::{Endpoint, Secret, ZenohConfig, ZenohNode};

use super::episodes::produce as produce_over;
use super::{ActorSetup, RunError, RunSummary};
use crate::env::GoalEnv;

/// Connects to the learner at `endpoint` with the run's secret from `secret_file` and produces
/// episodes until a budget or a stop, as over iceoryx2 (`icfg` gives the sizes and timeouts).
#[allow(clippy::too_many_arguments)]
pub(super) fn produce(
    setup: &ActorSetup,
    env: &mut dyn GoalEnv,
    endpoint: &Endpoint,
    secret_file: &Path,
    run_id: &str,
    task: TaskId,
    icfg: &IpcConfig,
    stop: &AtomicBool,
    ledger: &mut Option<LedgerWriter>,
) -> Result<RunSummary, RunError> {
    let secret = Secret::load(secret_file, run_id)?;
    let mut zcfg = ZenohConfig::new(run_id, task, icfg.n_params, endpoint.clone(), secret);
    zcfg.send_timeout = icfg.send_timeout;
    tracing::info!(%endpoint, "connecting to a remote learner over Zenoh");
    let node = ZenohNode::connect(&zcfg)?;
    let mut sink = node.episode_sink()?;
    let mut weights = node.weights_subscriber()?;
    let s = produce_over(setup, env, &mut sink, &mut weights, stop, ledger)?;
    tracing::info!(
        resent = sink.resent(),
        learner_appearances = sink.learner_appearances(),
        refused_frames = sink.refused(),
        "remote link"
    );
    Ok(s)
}
