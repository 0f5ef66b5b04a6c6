//! The actors' episode ledgers, read against what this learner received (see
//! [`crate::loops::delivery`]): the losses at the stop, and what a restarted actor's previous process lost.

use std::path::{Path, PathBuf};

use tracing::{info, warn};

use crate::loops::delivery::{ActorBook, LossReport};

/// Where actors keep their episode ledgers (`erher-actor run --ledger`).
pub(crate) fn ledger_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("ledger")
}

/// Whether a process runs (exists and is not a zombie).
fn pid_alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        // `pid (comm) S ...`: the state follows the last ')'.
        s.rsplit_once(')')
            .and_then(|(_, rest)| rest.trim_start().chars().next())
            .is_some_and(|c| !matches!(c, 'Z' | 'X'))
    })
}

/// Accounts the run's ledgers against what this learner received (see [`crate::loops::delivery`]).
pub(super) fn account_losses(book: &ActorBook, run_dir: &Path, started_ms: u64) -> Option<LossReport> {
    match erher_common::ledger::read_dir(&ledger_dir(run_dir)) {
        Ok(scan) => {
            for e in &scan.unreadable {
                warn!(error = %e, "skipping an unreadable episode ledger");
            }
            Some(book.account(&scan.entries, pid_alive, started_ms))
        }
        Err(e) => {
            warn!(error = %e, "cannot read the episode ledgers; lost episodes are not counted");
            None
        }
    }
}

/// Logs what the replaced incarnation of a restarted actor produced, and how much of it is lost.
pub(super) fn log_restart(book: &ActorBook, run_dir: &Path, started_ms: u64, actor: u32, old: u64) {
    let Some(r) = account_losses(book, run_dir, started_ms) else { return };
    match r.incarnations.iter().find(|c| c.actor_id == actor && c.incarnation == old) {
        Some(c) if c.lost_in_outbox + c.lost_in_flight > 0 => warn!(
            actor,
            incarnation = format!("{old:016x}"),
            produced = c.produced,
            received = c.received,
            lost_in_outbox = c.lost_in_outbox,
            lost_in_flight = c.lost_in_flight,
            "actor restarted; episodes of its previous process were lost"
        ),
        Some(c) => info!(
            actor,
            incarnation = format!("{old:016x}"),
            produced = c.produced,
            received = c.received,
            "actor restarted; nothing of its previous process was lost"
        ),
        None => {
            info!(actor, incarnation = format!("{old:016x}"), "actor restarted (its previous process kept no ledger)")
        }
    }
}
