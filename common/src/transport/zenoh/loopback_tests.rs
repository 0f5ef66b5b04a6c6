//! The Zenoh transport over real sessions on loopback TCP: delivery in order and once, acks,
//! weights to a late joiner, a wrong secret getting nothing through.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use super::*;
use crate::transport::{EpisodeSink, EpisodeSource, Stall, WeightsPublisher, WeightsSubscriber};
use crate::wire::tests::{sample_episode, sample_weights};

fn free_endpoint() -> Endpoint {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    Endpoint::parse(&format!("tcp/127.0.0.1:{port}")).unwrap()
}

fn cfg(run: &str, ep: &Endpoint, key: u8) -> ZenohConfig {
    ZenohConfig::new(run, TaskId::FetchReach, 40, ep.clone(), Secret::from_bytes(run, [key; 32]))
}

fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn episodes_arrive_once_in_order_weights_reach_a_late_actor_and_a_wrong_secret_gets_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let ep = free_endpoint();
    let learner = ZenohNode::listen(&cfg("loop", &ep, 1), &dir.path().join("users")).unwrap();
    let mut source = learner.episode_source().unwrap();
    let mut publisher = learner.weights_publisher(77).unwrap();
    publisher.publish(&sample_weights(TaskId::FetchReach, 40, 5)).unwrap();

    // A late actor gets the current weights by asking, without a new publish.
    let actor = ZenohNode::connect(&cfg("loop", &ep, 1)).unwrap();
    let mut sink = actor.episode_sink().unwrap();
    let mut weights = actor.weights_subscriber().unwrap();
    let w = weights.wait_latest(Duration::from_secs(20)).unwrap().expect("weights by query");
    assert_eq!((w.version, w.learner), (5, sample_weights(TaskId::FetchReach, 40, 5).learner));

    // The actor knows the learner from its beacon; episodes leave its outbox once acknowledged.
    wait_for("the beacon", Duration::from_secs(10), || {
        publisher.tick().unwrap();
        sink.flush(Duration::from_millis(10)).unwrap();
        sink.learner_present()
    });
    let mut delivered = 0;
    for seq in 0..20 {
        delivered += sink.send(&sample_episode(TaskId::FetchReach, 50, seq)).unwrap().delivered;
    }
    let r = sink.flush(Duration::from_secs(10)).unwrap();
    delivered += r.delivered;
    assert_eq!((delivered, r.pending), (20, 0), "every episode acknowledged");
    let mut seqs = Vec::new();
    wait_for("20 episodes", Duration::from_secs(10), || {
        source.recv(64, &mut |e| seqs.push(e.unwrap().meta.seq)).unwrap();
        seqs.len() >= 20
    });
    assert_eq!(seqs, (0..20).collect::<Vec<_>>());
    assert_eq!(source.stats().seq.missing, 0);
    assert_eq!(source.remote_stats().taken, 20);

    // Newer weights are pushed to the actor.
    publisher.publish(&sample_weights(TaskId::FetchReach, 40, 6)).unwrap();
    let w = weights.wait_latest(Duration::from_secs(10)).unwrap().expect("published weights");
    assert_eq!(w.version, 6);

    // An actor with another secret is refused at the handshake: nothing in, nothing out.
    let intruder = ZenohNode::connect(&cfg("loop", &ep, 2)).unwrap();
    let mut bad_sink = intruder.episode_sink().unwrap();
    let mut bad_weights = intruder.weights_subscriber().unwrap();
    let mut e = sample_episode(TaskId::FetchReach, 50, 0);
    e.meta.actor_id = 9;
    bad_sink.send(&e).unwrap();
    assert!(bad_weights.wait_latest(Duration::from_secs(3)).unwrap().is_none(), "no weights for a wrong secret");
    let r = bad_sink.flush(Duration::from_millis(500)).unwrap();
    assert_eq!((r.delivered, r.pending, r.stall), (0, 1, Some(Stall::NoLearner)));
    publisher.tick().unwrap();
    assert_eq!(source.recv(64, &mut |_| panic!("nothing may arrive")).unwrap(), 0);
    assert_eq!(source.remote_stats().frames, 20, "not even a frame of the intruder reached the learner");

    // A closed source (the learner stopping) takes and acknowledges nothing more: the actor keeps
    // the episode, and the counters stay what the actor was told.
    source.close();
    sink.send(&sample_episode(TaskId::FetchReach, 50, 20)).unwrap();
    let r = sink.flush(Duration::from_millis(1500)).unwrap();
    assert_eq!((r.delivered, r.pending), (0, 1), "no ack after close");
    let s = source.remote_stats();
    assert_eq!((s.frames, s.taken, s.queued), (20, 20, 0));
}

#[test]
fn a_restarted_learner_gets_what_the_old_one_never_acknowledged_without_an_actor_restart() {
    let dir = tempfile::tempdir().unwrap();
    let ep = free_endpoint();
    let c = cfg("restart", &ep, 3);
    let actor = ZenohNode::connect(&c).unwrap();
    let mut sink = actor.episode_sink().unwrap();
    let episode = |seq| sample_episode(TaskId::FetchReach, 50, seq);
    let mut seqs = Vec::new();
    {
        let learner = ZenohNode::listen(&c, &dir.path().join("users")).unwrap();
        let mut source = learner.episode_source().unwrap();
        let mut publisher = learner.weights_publisher(1).unwrap();
        wait_for("the first learner", Duration::from_secs(20), || {
            publisher.tick().unwrap();
            sink.flush(Duration::from_millis(10)).unwrap();
            sink.learner_present()
        });
        for seq in 0..5 {
            sink.send(&episode(seq)).unwrap();
        }
        assert_eq!(sink.flush(Duration::from_secs(10)).unwrap().pending, 0);
        wait_for("5 episodes", Duration::from_secs(10), || {
            source.recv(64, &mut |e| seqs.push(e.unwrap().meta.seq)).unwrap();
            seqs.len() >= 5
        });
    }
    // The learner is gone: what the actor makes now waits in its outbox.
    std::thread::sleep(BEACON_TIMEOUT + Duration::from_millis(500));
    for seq in 5..10 {
        sink.send(&episode(seq)).unwrap();
    }
    let r = sink.flush(Duration::from_millis(300)).unwrap();
    assert_eq!((r.pending, r.stall), (5, Some(Stall::NoLearner)));

    let learner = ZenohNode::listen(&c, &dir.path().join("users")).unwrap();
    let mut source = learner.episode_source().unwrap();
    let mut publisher = learner.weights_publisher(2).unwrap();
    wait_for("the outbox to drain into the new learner", Duration::from_secs(30), || {
        publisher.tick().unwrap();
        sink.flush(Duration::from_millis(20)).unwrap().pending == 0
    });
    wait_for("5 more episodes", Duration::from_secs(10), || {
        source.recv(64, &mut |e| seqs.push(e.unwrap().meta.seq)).unwrap();
        seqs.len() >= 10
    });
    assert_eq!(seqs, (0..10).collect::<Vec<_>>(), "each episode once, in order, across the restart");
    // The outbox can drain on the 1 s resend timer before the new learner's first beacon reaches
    // the actor (its route may not be in place for the first one; the learner beacons only when
    // ticked): keep ticking until the actor has seen it.
    wait_for("the new learner's beacon at the actor", Duration::from_secs(10), || {
        publisher.tick().unwrap();
        sink.flush(Duration::from_millis(10)).unwrap();
        sink.learner_appearances() >= 2
    });
    assert_eq!(source.stats().seq.missing, 0);
}

/// 300 TCP connections that never authenticate (more than Zenoh's default 100 pending handshakes)
/// do not hold up a real actor: it gets the weights within seconds, not after the idle ones time
/// out (issue 25: ~17 s with Zenoh's defaults).
#[test]
fn idle_unauthenticated_connections_do_not_delay_a_join() {
    let dir = tempfile::tempdir().unwrap();
    let ep = free_endpoint();
    let learner = ZenohNode::listen(&cfg("idle", &ep, 1), &dir.path().join("users")).unwrap();
    let mut publisher = learner.weights_publisher(77).unwrap();
    publisher.publish(&sample_weights(TaskId::FetchReach, 40, 5)).unwrap();
    let addr = ep.as_str().trim_start_matches("tcp/").to_string();
    let idle: Vec<std::net::TcpStream> = (0..300).filter_map(|_| std::net::TcpStream::connect(&addr).ok()).collect();
    assert!(idle.len() >= 250, "only {} idle connections opened", idle.len());
    let t = Instant::now();
    let actor = ZenohNode::connect(&cfg("idle", &ep, 1)).unwrap();
    let mut weights = actor.weights_subscriber().unwrap();
    let w = weights.wait_latest(Duration::from_secs(30)).unwrap().expect("weights despite the idle connections");
    assert_eq!(w.version, 5);
    let took = t.elapsed();
    assert!(took < Duration::from_secs(8), "the join took {took:?} behind {} idle connections", idle.len());
    drop(idle);
}
