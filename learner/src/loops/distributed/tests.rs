//! The learner loop in one process, over the in-process transport, with fake actors that make
//! synthetic episodes (no MuJoCo): the update ratio, the quota and the heartbeat that release
//! them, and the evaluation protocol, end to end.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use erher_common::TaskId;
use erher_common::quota::Credit;
use erher_common::transport::inproc::{self, InprocConfig};
use erher_common::transport::{EpisodeSink, WeightsSubscriber};
use erher_common::wire::WeightsMsg;
use erher_common::{Episode, EpisodeKind, EpisodeMeta, EvalTag};

use super::*;
use crate::run::row::COLUMNS;
use crate::run::rundir::StopReason;

/// A synthetic episode: `success` decides the last step's flag.
fn episode(task: TaskId, meta: EpisodeMeta, success: bool) -> Episode {
    let s = task.spec();
    let t = s.max_episode_steps;
    let mut ep = Episode::with_capacity(task, t);
    let v = |i: usize| ((i as f32 + meta.seq as f32) * 0.37).sin() * 0.1;
    ep.obs.extend((0..(t + 1) * s.obs_dim).map(v));
    ep.ag.extend((0..(t + 1) * s.goal_dim).map(|i| v(i + 5)));
    ep.goal.extend((0..s.goal_dim).map(|i| v(i + 9)));
    ep.actions.extend((0..t * s.act_dim).map(|i| v(i + 3)));
    ep.success.extend((0..t).map(|i| if i + 1 == t && success { 1.0 } else { 0.0 }));
    ep.meta = meta;
    ep
}

#[derive(Debug, Default)]
struct FakeStats {
    train: u64,
    eval: u64,
    /// Evaluation episodes run per evaluated epoch, and with how many evaluators listed.
    eval_by_epoch: std::collections::BTreeMap<u64, (u32, usize)>,
    quota_waits: u64,
    /// Training episodes made but never sent (lost in flight on purpose).
    lost: u32,
    /// Weights messages that repeated the version held (the learner's heartbeat).
    resends: u64,
    /// Training episodes made beyond the per-version limit (by an actor ignoring it).
    over_quota: u64,
}

/// How a fake actor departs from `erher-actor run`.
#[derive(Debug, Clone, Copy)]
struct Quirks {
    /// Honour the per-version limit and the learner's quota (false: produce without pause).
    obey_quota: bool,
    /// Lose this many training episodes made from version 2 on (never sent).
    lose: u32,
    /// This actor id never runs its evaluation share (sends training episodes only).
    never_eval: Option<u32>,
}

const OBEDIENT: Quirks = Quirks { obey_quota: true, lose: 0, never_eval: None };

/// Obeys the protocol as `erher-actor run` does: evaluation share first (success on even
/// indices), training episodes while its [`Credit`] allows, then waits for newer weights.
fn fake_actor(
    id: u32,
    cfg: &Config,
    quirks: Quirks,
    mut sink: impl EpisodeSink,
    mut sub: impl WeightsSubscriber,
    stop: &AtomicBool,
) -> FakeStats {
    let mut st = FakeStats::default();
    let mut w = loop {
        if let Some(w) = sub.wait_latest(Duration::from_millis(10)).unwrap() {
            break w;
        }
        if stop.load(Ordering::Relaxed) {
            return st;
        }
    };
    let task = cfg.task;
    let mut credit = Credit::for_config(cfg, w.episode_quota, w.learner, w.credit_serial);
    let (mut seq, mut ran) = (0u64, Vec::<(u64, u32)>::new());
    let take = |w: &mut WeightsMsg, n: WeightsMsg, credit: &mut Credit, st: &mut FakeStats| {
        st.resends += u64::from(n.version == w.version);
        credit.on_weights(n.episode_quota, n.learner, n.credit_serial);
        *w = n;
    };
    while !stop.load(Ordering::Relaxed) {
        if let Some(n) = sub.latest().unwrap() {
            take(&mut w, n, &mut credit, &mut st);
        }
        let job = w.evals.iter().filter(|_| quirks.never_eval != Some(id)).find_map(|r| {
            erher_common::eval::share(&w.eval_actors, id, r.episodes, r.done)
                .find(|&i| !ran.contains(&(r.epoch, i)))
                .map(|i| (r.epoch, r.version, i))
        });
        let meta = |kind, version| EpisodeMeta {
            actor_id: id,
            incarnation: 7,
            seq,
            policy_version: version,
            learner: w.learner,
            kind,
        };
        let ep = match job {
            Some((epoch, version, index)) => {
                ran.push((epoch, index));
                st.eval += 1;
                let e = st.eval_by_epoch.entry(epoch).or_insert((0, w.eval_actors.len()));
                e.0 += 1;
                episode(task, meta(EpisodeKind::Eval(EvalTag { epoch, index }), version), index % 2 == 0)
            }
            None if quirks.obey_quota && !credit.allows() => {
                st.quota_waits += 1;
                if let Some(n) = sub.wait_latest(Duration::from_millis(20)).unwrap() {
                    take(&mut w, n, &mut credit, &mut st);
                }
                continue;
            }
            None => {
                st.over_quota += u64::from(!credit.allows());
                credit.spend();
                st.train += 1;
                if w.version >= 2 && st.lost < quirks.lose {
                    st.lost += 1;
                    seq += 1;
                    continue;
                }
                episode(task, meta(EpisodeKind::Train, w.version), false)
            }
        };
        while sink.send(&ep).is_err() {
            std::thread::sleep(Duration::from_millis(1));
        }
        seq += 1;
    }
    let _ = sink.flush(Duration::from_millis(100));
    st
}

fn small_config() -> Config {
    let mut cfg = Config { task: TaskId::FetchReach, seed: 5, ..Config::default() };
    cfg.ddpg.hidden = 16;
    cfg.ddpg.layers = 1;
    cfg.ddpg.batch_size = 32;
    cfg.ddpg.precision = erher_common::config::Precision::Fp32;
    cfg.train.buffer_size = 10_000;
    cfg.train.cycles_per_epoch = 3;
    cfg.train.episodes_per_cycle = 2;
    cfg.train.updates_per_cycle = 4;
    cfg.train.eval_episodes = 4;
    cfg.actors.weights_every_updates = 4;
    cfg.budget.episodes = Some(18);
    cfg.validate().unwrap();
    cfg
}

fn serve_with_actors(cfg: &Config, actors: &[u32]) -> (Summary, Vec<FakeStats>, tempfile::TempDir) {
    serve_with(cfg, actors, OBEDIENT)
}

/// Serves `cfg` to fake actors on their own threads; panics if the run does not end within a
/// minute (a learner and actors waiting on each other).
fn serve_with(cfg: &Config, actors: &[u32], quirks: Quirks) -> (Summary, Vec<FakeStats>, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let n_params = erher_common::policy::MlpShape::new(13, 16, 1, 4).n_params();
    let mut icfg = InprocConfig::new(cfg.task);
    icfg.queue = 8;
    let (sink, mut source) = inproc::episode_channel(icfg);
    let (mut publisher, sub) = inproc::weights_channel(cfg.task, Some(n_params));
    let stop = Arc::new(AtomicBool::new(false));
    let handles: Vec<_> = actors
        .iter()
        .map(|&id| {
            let (sink, sub, stop, cfg) = (sink.clone(), sub.clone(), stop.clone(), cfg.clone());
            std::thread::spawn(move || fake_actor(id, &cfg, quirks, sink, sub, &stop))
        })
        .collect();
    drop(sink);
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let (cfg2, path) = (cfg.clone(), dir.path().to_path_buf());
    std::thread::spawn(move || {
        let opts = LearnerOptions { run_id: "inproc".into(), learner: 0xBEEF, ..LearnerOptions::default() };
        let _ = done_tx.send(
            Learner::start(&cfg2, &path, &opts, &mut source, &mut publisher)
                .and_then(Learner::run)
                .map_err(|e| format!("{e:#}")),
        );
    });
    let summary = done_rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the run hung: learner and actors wait on each other")
        .expect("serve");
    stop.store(true, Ordering::Relaxed);
    let stats = handles.into_iter().map(|h| h.join().unwrap()).collect();
    (summary, stats, dir)
}

fn rows(dir: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    assert_eq!(header, COLUMNS);
    lines.map(|l| header.iter().cloned().zip(l.split(',').map(String::from)).collect()).collect()
}

#[test]
fn one_actor_every_epoch_evaluated_once_at_the_ratio_with_nothing_in_the_buffer_from_evals() {
    let cfg = small_config();
    let (s, stats, dir) = serve_with_actors(&cfg, &[3]);
    let rows = rows(dir.path());
    assert_eq!(rows.len(), 3, "{rows:?}");
    let mut versions = Vec::new();
    for (e, r) in rows.iter().enumerate() {
        assert_eq!(
            (r["epoch"].as_str(), r["eval_episodes"].as_str(), r["eval_complete"].as_str()),
            (e.to_string().as_str(), "4", "true")
        );
        assert_eq!(r["eval_success"], "0.5", "indices 0 and 2 of 4 succeed: {r:?}");
        // 6 training episodes of 50 steps per epoch; evaluation episodes are neither steps nor stored.
        let want = (300 * (e + 1)).to_string();
        assert_eq!((&r["env_steps"], &r["buffer_transitions"]), (&want, &want), "{r:?}");
        versions.push(r["eval_version"].parse::<u64>().unwrap());
    }
    assert!(versions.windows(2).all(|w| w[0] < w[1]), "{versions:?}");
    assert_eq!(s.env_steps, 50 * s.episodes);
    assert!((18..=20).contains(&s.episodes), "{s:?}");
    // Exactly `updates_per_cycle` per `episodes_per_cycle` (at most one cycle behind).
    assert!(s.updates <= 2 * s.episodes && s.updates + 4 >= 2 * s.episodes, "{s:?}");
    assert_eq!(
        (s.incomplete_evals, s.evals.len(), s.stop_reason.map(StopReason::as_str)),
        (0, 3, Some("episodes-budget"))
    );
    // The actor made exactly the evaluation episodes asked of it, and waited on the quota.
    assert_eq!(stats[0].eval, 12, "{stats:?}");
    assert!(stats[0].quota_waits > 0 && stats[0].train >= s.episodes, "{stats:?}");
}

#[test]
fn two_actors_share_each_evaluation_without_running_an_episode_twice() {
    let cfg = small_config();
    let (s, stats, dir) = serve_with_actors(&cfg, &[0, 1]);
    let rows = rows(dir.path());
    assert_eq!(rows.len(), 3);
    assert!(rows.iter().all(|r| r["eval_episodes"] == "4" && r["eval_complete"] == "true"), "{rows:?}");
    assert_eq!(s.evals.len(), 3);
    // Each evaluation's 4 episodes ran once in all; split 2 + 2 (the share follows the ids) when
    // both actors were listed as evaluators. An actor is listed once the learner has heard from
    // it and no evaluation is open, which under load may come after the first epoch's end (then
    // the other runs all 4). Listing it while an evaluation was open made the joiner rerun an
    // episode the other had under way (a sum of 5: seen once in 7 runs of this binary under load).
    let mut shared = 0;
    for epoch in 0..3 {
        let ran: Vec<(u32, usize)> =
            stats.iter().map(|st| st.eval_by_epoch.get(&epoch).copied().unwrap_or((0, 0))).collect();
        assert_eq!(ran[0].0 + ran[1].0, 4, "epoch {epoch}: {stats:?}");
        if ran.iter().all(|&(n, listed)| n > 0 && listed == 2) {
            assert_eq!((ran[0].0, ran[1].0), (2, 2), "epoch {epoch}: {stats:?}");
            shared += 1;
        }
    }
    assert!(shared >= 1, "no evaluation was shared: {stats:?}");
}

/// An actor id that sends training episodes but never its evaluation share (issue 25: the
/// epoch rows stayed incomplete for good) is left out of the evaluators after
/// [`crate::loops::eval_duty::SILENCE`]; the other actor runs its share and every row completes.
#[test]
fn an_actor_that_never_evaluates_loses_its_share_and_the_rows_complete() {
    let cfg = small_config();
    let (s, stats, dir) = serve_with(&cfg, &[0, 1], Quirks { never_eval: Some(1), ..OBEDIENT });
    let rows = rows(dir.path());
    assert_eq!(rows.len(), 3, "{s:?}");
    assert!(rows.iter().all(|r| r["eval_episodes"] == "4" && r["eval_complete"] == "true"), "{rows:?}");
    assert_eq!(stats[1].eval, 0, "{stats:?}");
    assert_eq!(stats[0].eval, 12, "{stats:?}");
}

/// An actor whose whole share of a version is lost in flight waits for newer weights while the
/// learner, having received nothing, has nothing to train on: only the heartbeat (the same
/// version re-sent after a second idle) releases it, and the run completes.
#[test]
fn the_heartbeat_releases_an_actor_whose_episodes_were_lost() {
    // No lead: an episode held in hand would reach the learner and release the actor itself.
    let mut cfg = small_config();
    cfg.actors.lead_episodes = 0;
    let quota = cfg.max_episodes_per_version();
    let (s, stats, dir) = serve_with(&cfg, &[0], Quirks { obey_quota: true, lose: quota, never_eval: None });
    assert_eq!(stats[0].lost, quota, "{stats:?}");
    assert!(stats[0].resends >= 1, "no heartbeat reached the actor: {stats:?}");
    assert_eq!((s.stop_reason.map(StopReason::as_str), s.evals.len()), (Some("episodes-budget"), 3), "{s:?}");
    assert!(s.episodes >= 18 && s.env_steps == 50 * s.episodes, "{s:?}");
    assert_eq!(rows(dir.path()).len(), 3);
}

/// An actor that ignores its quota floods the queue: the learner takes data only while its
/// updates are not behind, so the update ratio and the epoch boundaries still hold (and the
/// episodes beyond the budget are never taken).
#[test]
fn a_flooding_actor_is_held_back_and_the_ratio_holds() {
    let cfg = small_config();
    let (s, stats, dir) = serve_with(&cfg, &[0], Quirks { obey_quota: false, lose: 0, never_eval: None });
    assert!(stats[0].over_quota > 0, "the actor kept to its quota: {stats:?}");
    assert!(stats[0].train > s.episodes, "{stats:?} {s:?}");
    // 4 updates per 2 episodes, at most one cycle of updates short at the stop.
    assert!(s.updates <= 2 * s.episodes && s.updates + 4 >= 2 * s.episodes, "{s:?}");
    let rows = rows(dir.path());
    assert_eq!(rows.len(), 3);
    for (e, r) in rows.iter().enumerate() {
        assert_eq!(r["env_steps"], (300 * (e + 1)).to_string(), "{r:?}");
        assert_eq!(r["eval_episodes"], "4", "{r:?}");
    }
}

/// The fake actors make episodes far faster than the learner trains on them, so every episode
/// waits at the learner: its lag is what the flow control lets queue up. Each plan version grants
/// what the learner consumes in it, and the version announcing an epoch's evaluation grants
/// nothing, so the lag stays flat over 30 epochs (before, that announcement granted a share per
/// epoch that never drained, and with 2 actors the rounded-up quotas made a surplus per version:
/// the lag climbed epoch by epoch to what the queue holds: 1.8–2.5 versions over the last 10
/// epochs with one actor, 1.7–3.3 with two; now 0.17 and 0–0.33).
#[test]
fn policy_lag_stays_flat_when_the_actors_outpace_the_learner() {
    // One actor, 2 episodes per version; two actors, 3 per version, whose shares of 1.5 round up
    // to 2 (the version now stretches to the 4 episodes).
    for (actors, every) in [(&[0][..], 4), (&[0, 1], 6)] {
        let mut cfg = small_config();
        cfg.actors.weights_every_updates = every;
        cfg.budget.episodes = Some(180);
        let (s, _, dir) = serve_with_actors(&cfg, actors);
        let lags: Vec<f64> = rows(dir.path()).iter().map(|r| r["policy_lag"].parse().unwrap()).collect();
        assert_eq!(lags.len(), 30, "{s:?}");
        let late = lags[20..].iter().sum::<f64>() / 10.0;
        assert!(late <= 1.0, "{} actor(s): lag per epoch {lags:?}", actors.len());
    }
}
