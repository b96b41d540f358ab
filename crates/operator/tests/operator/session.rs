//! Sessions as a ground station lives them: connect, heartbeat, command,
//! events; drops and resumes; daemon restarts; the window, telemetry and
//! the queue's bound.

use std::collections::BTreeMap;
use std::time::Duration;

use mxd_operator::Inbound;
use mxd_operator::client::{Client, WatchItem, Watcher};
use mxd_operator::events::{CommandStatus, OutboundEvent, Stage, TelemetryOverlay};
use mxd_operator::queue::PublishError;
use mxd_operator::wire::{Hello, PROTOCOL_VERSION, ServerMessage};

use crate::util::*;

pub fn state(n: u64) -> OutboundEvent {
    OutboundEvent::StateChanged {
        from: format!("S{}", n - 1),
        to: format!("S{n}"),
    }
}

/// The next event, skipping telemetry and connection notices.
pub async fn next_event(w: &mut Watcher) -> mxd_operator::wire::EventMessage {
    loop {
        match tokio::time::timeout(RESULT_TIMEOUT, w.next())
            .await
            .expect("an event in time")
            .expect("watcher connects")
        {
            WatchItem::Event(e) => return e,
            WatchItem::Disconnected(r) => panic!("disconnected: {r}"),
            _ => continue,
        }
    }
}

async fn connected(w: &mut Watcher) -> mxd_operator::wire::Welcome {
    match w.next().await.expect("watcher connects") {
        WatchItem::Connected(welcome) => welcome,
        other => panic!("{other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_session_heartbeats_a_signed_launch_and_ordered_events() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let alice = signer(dir.path(), "alice", ALICE);

    let mut watcher = Watcher::with_key(&d.url(), "alice", None, key(ALICE));
    let welcome = connected(&mut watcher).await;
    assert_eq!((welcome.resume_from, welcome.last_seq), (1, 0));

    let mut console = d.client("alice").await;
    for _ in 0..3 {
        console.heartbeat().await.unwrap();
        // Heartbeats closer than `heartbeat_coalesce` count as one.
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    wait_until("three heartbeats", || d.heartbeats("alice") == 3).await;

    for n in 1..=3 {
        assert_eq!(d.handle.publish(state(n)).await.unwrap(), n);
    }
    let go = alice.sign(launch(), "go").unwrap();
    let r = console.command(&go, RESULT_TIMEOUT).await.unwrap();
    assert!(r.accepted(), "{r:?}");
    assert_eq!(r.stage, Stage::Executor);
    assert_eq!(r.command_id, go.id());
    assert_eq!(r.reason, "launch done");
    assert!(r.audit_hash.is_some());
    let commands = d.commands();
    assert_eq!(commands.len(), 1);
    assert_eq!(commands[0].action(), &launch());
    assert_eq!(commands[0].rationale(), "go");

    let mut seen = Vec::new();
    for _ in 0..4 {
        seen.push(next_event(&mut watcher).await);
    }
    assert_eq!(seen.iter().map(|e| e.seq).collect::<Vec<_>>(), [1, 2, 3, 4]);
    assert_eq!(seen[0].event, state(1));
    assert_eq!(seen[2].event, state(3));
    assert_eq!(
        seen[3].event,
        OutboundEvent::CommandResult {
            command_id: go.id(),
            status: CommandStatus::Accepted,
            stage: Stage::Executor,
            reason: "launch done".into()
        }
    );

    console.close().await;
    wait_until("the disconnect", || {
        d.inbound
            .lock()
            .unwrap()
            .iter()
            .any(|m| matches!(m, Inbound::Disconnected { .. }))
    })
    .await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_drop_the_client_resumes_and_gets_every_event_exactly_once_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    for n in 1..=3 {
        d.handle.publish(state(n)).await.unwrap();
    }
    let mut w = Watcher::with_key(&d.url(), "alice", None, key(ALICE));
    connected(&mut w).await;
    let mut got = vec![next_event(&mut w).await.seq, next_event(&mut w).await.seq];
    // Event 2 was processed but not acknowledged; 3 may be in flight.
    w.disconnect();
    for n in 4..=6 {
        d.handle.publish(state(n)).await.unwrap();
    }
    let welcome = connected(&mut w).await;
    assert_eq!(welcome.resume_from, 3);
    assert_eq!(welcome.last_seq, 6);
    for _ in 3..=6 {
        got.push(next_event(&mut w).await.seq);
    }
    assert_eq!(got, [1, 2, 3, 4, 5, 6]);
    assert_eq!(w.duplicates, 0);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_daemon_restart_keeps_undelivered_events_and_the_numbering() {
    let dir = tempfile::tempdir().unwrap();
    let state_dir = dir.path().join("state");
    let d = Daemon::start(config(&state_dir), accept_all).await;
    for n in 1..=5 {
        d.handle.publish(state(n)).await.unwrap();
    }
    // A ground station takes three and acknowledges them.
    let mut w = Watcher::with_key(&d.url(), "alice", None, key(ALICE));
    connected(&mut w).await;
    for _ in 0..3 {
        next_event(&mut w).await;
    }
    w.next().await.ok(); // acknowledges 3, then returns whatever comes
    drop(w);
    wait_until("the ack", || {
        std::fs::read_to_string(state_dir.join("queue/events.jsonl"))
            .unwrap()
            .contains(r#"{"t":"ack","seq":3}"#)
    })
    .await;
    d.stop().await;

    let d = Daemon::start(config(&state_dir), accept_all).await;
    assert_eq!(d.handle.publish(state(6)).await.unwrap(), 6);
    let mut fresh = Watcher::with_key(&d.url(), "bob", None, key(BOB));
    let welcome = connected(&mut fresh).await;
    assert_eq!(
        (welcome.acked, welcome.resume_from, welcome.last_seq),
        (3, 4, 6)
    );
    let got: Vec<OutboundEvent> = [
        next_event(&mut fresh).await,
        next_event(&mut fresh).await,
        next_event(&mut fresh).await,
    ]
    .into_iter()
    .map(|e| e.event)
    .collect();
    assert_eq!(got, [state(4), state(5), state(6)]);
    d.stop().await;
}

async fn raw_subscriber(d: &Daemon) -> Client {
    Client::connect_signed(
        &d.url(),
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "alice".into(),
            last_seq: None,
            subscribe: true,
        },
        &key(ALICE),
    )
    .await
    .unwrap()
}

async fn events_within(c: &mut Client, quiet: Duration) -> Vec<u64> {
    let mut seqs = Vec::new();
    while let Some(m) = c.recv_timeout(quiet).await.unwrap() {
        if let ServerMessage::Event(e) = m {
            seqs.push(e.seq);
        }
    }
    seqs
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_does_not_ack_gets_one_window_of_events() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.window = 3;
    let d = Daemon::start(cfg, accept_all).await;
    for n in 1..=10 {
        d.handle.publish(state(n)).await.unwrap();
    }
    let mut c = raw_subscriber(&d).await;
    assert_eq!(c.welcome().window, 3);
    assert_eq!(
        events_within(&mut c, Duration::from_millis(300)).await,
        [1, 2, 3]
    );
    c.ack(3).await.unwrap();
    assert_eq!(
        events_within(&mut c, Duration::from_millis(300)).await,
        [4, 5, 6]
    );
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_is_coalesced_to_the_newest_snapshot() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.telemetry_interval = Duration::from_millis(200);
    let d = Daemon::start(cfg, accept_all).await;
    let mut c = raw_subscriber(&d).await;
    for i in 0..50 {
        d.handle.telemetry(TelemetryOverlay {
            battery_pct: Some(f64::from(i)),
            state: Some("FLY_MISSION".into()),
            ..TelemetryOverlay::default()
        });
    }
    let mut received = Vec::new();
    while received.last() != Some(&49.0) {
        match c.recv_timeout(RESULT_TIMEOUT).await.unwrap() {
            Some(ServerMessage::Telemetry(t)) => received.push(t.overlay.battery_pct.unwrap()),
            Some(_) => {}
            None => panic!("the newest overlay never came: {received:?}"),
        }
    }
    assert!(received.len() <= 3, "not coalesced: {received:?}");
    // Nothing new, nothing sent.
    assert!(
        c.recv_timeout(Duration::from_millis(500))
            .await
            .unwrap()
            .is_none(),
        "an unchanged overlay was sent again"
    );
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_the_bound_events_are_refused_loudly_and_reported_when_there_is_room() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.queue.capacity = 3;
    let d = Daemon::start(cfg, accept_all).await;
    for n in 1..=3 {
        d.handle.publish(state(n)).await.unwrap();
    }
    for n in 4..=5 {
        match d.handle.publish(state(n)).await {
            Err(PublishError::Full { kind, refused, .. }) => {
                assert_eq!(kind, "state_changed");
                assert_eq!(refused, n - 3);
            }
            other => panic!("{other:?}"),
        }
    }
    let mut c = raw_subscriber(&d).await;
    assert_eq!(c.welcome().refused_pending, 2);
    assert_eq!(
        events_within(&mut c, Duration::from_millis(300)).await,
        [1, 2, 3]
    );
    c.ack(3).await.unwrap();
    let overflow = loop {
        match c.recv_timeout(RESULT_TIMEOUT).await.unwrap() {
            Some(ServerMessage::Event(e)) => break e,
            Some(_) => continue,
            None => panic!("no overflow report"),
        }
    };
    assert_eq!(overflow.seq, 4);
    match overflow.event {
        OutboundEvent::Overflow { refused, kinds, .. } => {
            assert_eq!(refused, 2);
            assert_eq!(kinds, BTreeMap::from([("state_changed".to_string(), 2)]));
        }
        other => panic!("{other:?}"),
    }
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_client_is_cut_off_and_reported_disconnected() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.heartbeat_interval = Duration::from_millis(50);
    cfg.idle_timeout = Duration::from_millis(300);
    let d = Daemon::start(cfg, accept_all).await;
    let mut c = d.client("alice").await;
    let reason = loop {
        match c.recv().await {
            Err(e) => break e.to_string(),
            Ok(_) => continue,
        }
    };
    assert!(reason.contains("nothing received"), "{reason}");
    wait_until("the disconnect", || {
        d.inbound
            .lock()
            .unwrap()
            .iter()
            .any(|m| matches!(m, Inbound::Disconnected { reason, .. } if reason.contains("nothing received")))
    })
    .await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_server_on_a_state_directory_in_use_is_refused_and_a_stopped_ones_is_free() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(dir.path()), accept_all).await;
    match mxd_operator::server::OperatorServer::start(config(dir.path())).await {
        Err(mxd_operator::server::StartError::Locked { path }) => assert_eq!(path, dir.path()),
        other => panic!("expected Locked, got {:?}", other.map(|_| ())),
    }
    // Stopped, its directory is free at once for the next start.
    d.stop().await;
    Daemon::start(config(dir.path()), accept_all)
        .await
        .stop()
        .await;
}
