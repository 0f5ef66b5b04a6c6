//! The actor loop over the in-process transport, with real MuJoCo when its assets are installed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use erher_common::TaskId;
use erher_common::config::Config;
use erher_common::eval::eval_seed;
use erher_common::policy::ActorPolicy;
use erher_common::wire::{EvalRequest, PolicySnapshot, WeightsMsg};
use erher_common::{Episode, EpisodeKind, EvalTag};
use rand::SeedableRng;

use super::weights::{WeightsState, stats_of};
use super::*;
use crate::rollout::{self, Scratch};
use erher_common::transport::inproc::{self, InprocConfig};
use erher_common::transport::{EpisodeSource, WeightsPublisher};

#[test]
fn seeds_differ_per_actor_and_incarnation() {
    let a = actor_seed(1, 0, 7);
    assert_eq!(a, actor_seed(1, 0, 7));
    assert_ne!(a, actor_seed(1, 1, 7));
    assert_ne!(a, actor_seed(1, 0, 8));
    assert_ne!(a, actor_seed(2, 0, 7));
    assert_ne!(draw_incarnation().unwrap(), draw_incarnation().unwrap());
}

#[test]
fn config_errors_name_the_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, "[ddpg]\npolyak = 1.5\n").unwrap();
    let e = load_config(&p).unwrap_err();
    assert!(e.is_bad_input());
    let msg = e.to_string();
    assert!(msg.contains("bad.toml") && msg.contains("ddpg.polyak"), "{msg}");
    std::fs::write(&p, "[actors]\nevry = 3\n").unwrap();
    let msg = load_config(&p).unwrap_err().to_string();
    assert!(msg.contains("bad.toml") && msg.contains("evry"), "{msg}");
    let msg = load_config(&dir.path().join("missing.toml")).unwrap_err().to_string();
    assert!(msg.contains("missing.toml"), "{msg}");
}

fn snapshot(n: usize, task: TaskId, w: f32) -> PolicySnapshot {
    let spec = task.spec();
    PolicySnapshot {
        params: (0..n).map(|i| w * ((i % 7) as f32 - 3.0)).collect(),
        obs_mean: vec![0.0; spec.obs_dim],
        obs_std: vec![1.0; spec.obs_dim],
        goal_mean: vec![0.0; spec.goal_dim],
        goal_std: vec![1.0; spec.goal_dim],
    }
}

/// The whole loop over the in-process transport: weights first, the evaluation episodes of
/// this actor's share before any training episode (with the evaluated weights and the
/// evaluation's seeds, exactly as a direct deterministic rollout), then training episodes.
#[test]
fn loop_runs_its_evaluation_share_first_then_stamped_training_episodes() {
    let Ok(assets) = tasks::find_assets_dir() else {
        println!("note: MuJoCo assets not installed; skipping");
        return;
    };
    let mut cfg = Config { task: TaskId::FetchReach, seed: 3, ..Config::default() };
    cfg.ddpg.hidden = 8;
    cfg.ddpg.layers = 1;
    cfg.actors.max_episodes_per_version = 3;
    let setup = ActorSetup::from_config(&cfg, 5, 99, Some(5));
    let model = tasks::load_model(cfg.task, &assets).unwrap();
    let mut env = tasks::make_env(cfg.task, model.clone()).unwrap();
    let n = setup.shape.n_params();
    let (mut sink, mut source) = inproc::episode_channel(InprocConfig::new(cfg.task));
    let (mut publisher, mut sub) = inproc::weights_channel(cfg.task, Some(n));
    let eval_policy = snapshot(n, cfg.task, 0.3);
    let msg = WeightsMsg {
        task: cfg.task,
        version: 17,
        learner: 0xAB,
        policy: snapshot(n, cfg.task, 0.01),
        episode_quota: 0,
        credit_serial: 0,
        // Actor 5 shares with actor 2 (slot 0): it runs indices 1, 3 and 5, of which 3 is done.
        evals: vec![EvalRequest { epoch: 4, version: 16, episodes: 6, done: 1 << 3, policy: eval_policy.clone() }],
        eval_actors: vec![2, 5],
    };
    publisher.publish(&msg).unwrap();
    let stop = AtomicBool::new(false);
    let s = produce(&setup, env.as_mut(), &mut sink, &mut sub, &stop, &mut None).unwrap();
    let want = RunSummary {
        episodes: 5,
        delivered: 5,
        eval_episodes: 2,
        weights_versions: 1,
        last_version: Some(17),
        pending_lost: 0,
        signalled: false,
    };
    assert_eq!(s, want);
    let mut got = Vec::new();
    source
        .recv(10, &mut |r| {
            let ep = r.unwrap();
            ep.check_shape().unwrap();
            got.push(ep.clone());
        })
        .unwrap();
    let kinds: Vec<_> = got.iter().map(|e| e.meta.kind).collect();
    let eval = |index| EpisodeKind::Eval(EvalTag { epoch: 4, index });
    assert_eq!(kinds, [eval(1), eval(5), EpisodeKind::Train, EpisodeKind::Train, EpisodeKind::Train]);
    for (i, e) in got.iter().enumerate() {
        let m = e.meta;
        assert_eq!((m.actor_id, m.incarnation, m.seq, m.learner), (5, 99, i as u64, 0xAB));
        assert_eq!(m.policy_version, if i < 2 { 16 } else { 17 });
    }
    // An evaluation episode is a deterministic rollout of the evaluated weights from the
    // evaluation's seed, whoever runs it.
    let mut direct_env = tasks::make_env(cfg.task, model).unwrap();
    let mut p = eval_policy.clone();
    let (o, g) = stats_of(&mut p);
    let mut pol = ActorPolicy::new(setup.shape.clone(), p.params, o, g, setup.clip, setup.max_u).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(eval_seed(cfg.seed, 4, 5));
    let mut direct = Episode::with_capacity(cfg.task, 50);
    rollout::run_episode(direct_env.as_mut(), &mut pol, None, &mut rng, &mut Scratch::default(), &mut direct).unwrap();
    assert_eq!((&direct.obs, &direct.actions, &direct.ag), (&got[1].obs, &got[1].actions, &got[1].ag));
    assert_ne!(got[0].obs, got[1].obs, "each index has its own reset");
}

/// Evaluation episodes of a request are made once per process, even while the learner has
/// not marked them done yet; an actor outside the share runs none.
#[test]
fn evaluation_episodes_are_not_repeated_and_only_listed_actors_run_them() {
    let mut cfg = Config { task: TaskId::FetchReach, ..Config::default() };
    cfg.ddpg.hidden = 4;
    cfg.ddpg.layers = 1;
    let setup = ActorSetup::from_config(&cfg, 1, 2, None);
    let n = setup.shape.n_params();
    let mut msg = WeightsMsg {
        task: cfg.task,
        version: 3,
        learner: 9,
        policy: snapshot(n, cfg.task, 0.1),
        episode_quota: 0,
        credit_serial: 0,
        evals: vec![EvalRequest { epoch: 0, version: 3, episodes: 2, done: 0, policy: snapshot(n, cfg.task, 0.2) }],
        eval_actors: vec![1],
    };
    let mut st = WeightsState::new(&setup, &mut msg.clone()).unwrap();
    let jobs: Vec<_> = std::iter::from_fn(|| st.next_eval(1).unwrap()).map(|j| j.index).collect();
    assert_eq!(jobs, [0, 1]);
    // The same request again (the learner has not seen the results yet): nothing new.
    st.apply(&mut msg.clone()).unwrap();
    assert_eq!(st.next_eval(1).unwrap(), None);
    // The request closed, then a new one: its episodes run.
    msg.evals[0].epoch = 1;
    st.apply(&mut msg.clone()).unwrap();
    assert_eq!(st.next_eval(1).unwrap().map(|j| (j.epoch, j.index)), Some((1, 0)));
    assert_eq!(st.ran.len(), 1, "closed requests are forgotten");
    assert_eq!(st.next_eval(7).unwrap(), None, "actor 7 is not in the share");
}

/// Without a learner the actor produces at most `OUTBOX_BOUND + 1` episodes, then only waits
/// (sleeping) until stopped, and reports the undelivered ones as lost.
#[test]
fn without_a_learner_production_pauses_at_the_outbox_bound() {
    let Some(s) = run_without_learner(0, 0, 0) else { return };
    assert_eq!(s.episodes, OUTBOX_BOUND as u64 + 1, "{s:?}");
    assert_eq!((s.delivered, s.pending_lost, s.signalled), (0, s.episodes, true), "{s:?}");
}

#[test]
fn without_new_weights_production_pauses_at_the_per_version_limit() {
    let Some(s) = run_without_learner(2, 0, 0) else { return };
    assert_eq!(s.episodes, 2, "{s:?}");
    assert!(s.signalled);
    // The learner's quota (its share for this actor) lowers the limit.
    let Some(s) = run_without_learner(2, 1, 0) else { return };
    assert_eq!(s.episodes, 1, "{s:?}");
    // The lead adds its episodes once, on top of the share.
    let Some(s) = run_without_learner(2, 1, 1) else { return };
    assert_eq!(s.episodes, 2, "{s:?}");
    let Some(s) = run_without_learner(2, 0, 3) else { return };
    assert_eq!(s.episodes, 5, "{s:?}");
}

/// Runs the actor loop for 1.5 s with weights once published and no learner reading.
fn run_without_learner(per_version: u32, quota: u32, lead: u32) -> Option<RunSummary> {
    let Ok(assets) = tasks::find_assets_dir() else {
        println!("note: MuJoCo assets not installed; skipping");
        return None;
    };
    let mut cfg = Config { task: TaskId::FetchReach, ..Config::default() };
    cfg.ddpg.hidden = 4;
    cfg.ddpg.layers = 1;
    let mut setup = ActorSetup::from_config(&cfg, 1, 2, Some(50));
    setup.send_timeout = Duration::from_millis(20);
    setup.max_episodes_per_version = per_version;
    setup.lead_episodes = lead;
    let mut env = tasks::make_env(cfg.task, tasks::load_model(cfg.task, &assets).unwrap()).unwrap();
    let n = setup.shape.n_params();
    let mut icfg = InprocConfig::new(cfg.task);
    icfg.send_timeout = Duration::from_millis(20);
    let (mut sink, source) = inproc::episode_channel(icfg);
    drop(source);
    let (mut publisher, mut sub) = inproc::weights_channel(cfg.task, Some(n));
    let msg = WeightsMsg {
        version: 1,
        policy: snapshot(n, cfg.task, 0.0),
        episode_quota: quota,
        ..WeightsMsg::empty(cfg.task)
    };
    publisher.publish(&msg).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stopper = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(1500));
            stop.store(true, Ordering::Relaxed);
        })
    };
    let t = Instant::now();
    let s = produce(&setup, env.as_mut(), &mut sink, &mut sub, &stop, &mut None).unwrap();
    stopper.join().unwrap();
    assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
    Some(s)
}

#[test]
fn a_stop_before_the_first_weights_returns_at_once() {
    let Ok(assets) = tasks::find_assets_dir() else {
        println!("note: MuJoCo assets not installed; skipping");
        return;
    };
    let cfg = Config::default();
    let setup = ActorSetup::from_config(&cfg, 0, 1, None);
    let mut env = tasks::make_env(cfg.task, tasks::load_model(cfg.task, &assets).unwrap()).unwrap();
    let (mut sink, _source) = inproc::episode_channel(InprocConfig::new(cfg.task));
    let (_publisher, mut sub) = inproc::weights_channel(cfg.task, None);
    let stop = AtomicBool::new(true);
    let s = produce(&setup, env.as_mut(), &mut sink, &mut sub, &stop, &mut None).unwrap();
    assert!(s.signalled && s.episodes == 0);
}
