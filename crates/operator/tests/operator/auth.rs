//! Sessions and the link's limits: a peer without the operator's key gets
//! nothing and counts for nothing, what a session sends is bound to it,
//! and floods close the offender without reaching the executor.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use mxd_operator::client::{Client, ClientError};
use mxd_operator::session::{Nonce, beat_bytes, hello_bytes, sign};
use mxd_operator::wire::{Hello, PROTOCOL_VERSION, ServerMessage};
use mxd_operator::{Action, Inbound, TelemetryOverlay};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use crate::session::state;
use crate::util::*;

type Raw =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A bare WebSocket: what a script without a key can do.
async fn raw(url: &str) -> (Raw, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let challenge = next_json(&mut ws).await.expect("a challenge first");
    assert_eq!(challenge["type"], "challenge", "{challenge}");
    (ws, challenge)
}

/// The next text frame as JSON; `None` once the connection is closed.
async fn next_json(ws: &mut Raw) -> Option<Value> {
    loop {
        match tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("the daemon answers or closes within 5 s")
        {
            Some(Ok(Message::Text(t))) => return Some(serde_json::from_str(&t).unwrap()),
            Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return None,
            Some(Ok(_)) => continue,
        }
    }
}

/// Everything until the daemon closes the connection.
async fn until_closed(ws: &mut Raw) -> Vec<Value> {
    let mut got = Vec::new();
    while let Some(v) = next_json(ws).await {
        got.push(v);
    }
    got
}

fn overlay() -> TelemetryOverlay {
    TelemetryOverlay {
        lat_deg: Some(1.0),
        lon_deg: Some(2.0),
        alt_rel_m: Some(30.0),
        armed: true,
        state: Some("FLY_MISSION".into()),
        ..TelemetryOverlay::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_without_the_key_gets_nothing_and_counts_for_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    for n in 1..=3 {
        d.handle.publish(state(n)).await.unwrap();
    }
    d.handle.telemetry(overlay());

    // The issue's attacker: the operator id only, an unsigned hello, then
    // heartbeats and an ack, as fast as it likes.
    let (mut ws, challenge) = raw(&d.url()).await;
    assert_eq!(challenge["nonce"].as_str().unwrap().len(), 64);
    let hello = json!({"type": "hello", "v": 1, "operator_id": "alice", "subscribe": true});
    ws.send(Message::text(hello.to_string())).await.unwrap();
    for _ in 0..3 {
        let _ = ws
            .send(Message::text(r#"{"type":"heartbeat","v":1}"#))
            .await;
        let _ = ws
            .send(Message::text(r#"{"type":"ack","v":1,"seq":3}"#))
            .await;
    }
    let got = until_closed(&mut ws).await;
    assert_eq!(got.len(), 1, "{got:#?}");
    assert_eq!(got[0]["code"], "unauthenticated", "{got:#?}");

    // A hello with someone else's signature, and heartbeats before any hello.
    let (mut ws, _) = raw(&d.url()).await;
    let mut forged = hello.clone();
    forged["signature"] = sign(&key(MALLORY), b"anything").into();
    ws.send(Message::text(forged.to_string())).await.unwrap();
    let got = until_closed(&mut ws).await;
    assert!(
        got.iter().all(|m| m["type"] == "error"),
        "a forged hello got {got:#?}"
    );
    let (mut ws, _) = raw(&d.url()).await;
    ws.send(Message::text(r#"{"type":"heartbeat","v":1}"#))
        .await
        .unwrap();
    let got = until_closed(&mut ws).await;
    assert_eq!(got[0]["code"], "unauthenticated", "{got:#?}");

    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        d.inbound.lock().unwrap().is_empty(),
        "an unauthenticated peer reached the executor: {:?}",
        d.inbound.lock().unwrap()
    );
    let queue = std::fs::read_to_string(d.state_dir.join("queue/events.jsonl")).unwrap();
    assert!(!queue.contains(r#""t":"ack""#), "its ack moved the queue");
    let refused = d.handle.refused();
    // The first peer's heartbeats and acks while its hello was refused, and
    // the last one's heartbeat before any hello, count as unauthenticated.
    assert_eq!(refused.hellos, 2, "{refused:?}");
    assert!(refused.unauthenticated >= 1, "{refused:?}");

    // The operator with the key gets everything it was missing.
    let mut w = mxd_operator::client::Watcher::with_key(&d.url(), "alice", None, key(ALICE));
    assert!(matches!(
        w.next().await.unwrap(),
        mxd_operator::client::WatchItem::Connected(_)
    ));
    assert_eq!(crate::session::next_event(&mut w).await.seq, 1);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hello_is_good_for_its_own_connection_and_vehicle_only() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.vehicle_id = "drone-7".into();
    let d = Daemon::start(cfg, accept_all).await;
    let hello = |nonce: &str, vehicle: &str| {
        let nonce = Nonce::from_text(nonce).unwrap();
        let bytes = hello_bytes(&nonce, vehicle, "alice", None, true);
        json!({"type": "hello", "v": 1, "operator_id": "alice", "subscribe": true,
               "signature": sign(&key(ALICE), &bytes)})
    };

    let (mut first, challenge) = raw(&d.url()).await;
    assert_eq!(challenge["vehicle_id"], "drone-7");
    let good = hello(challenge["nonce"].as_str().unwrap(), "drone-7");
    // Read off the wire and replayed on a connection of the attacker's own.
    let (mut second, _) = raw(&d.url()).await;
    second.send(Message::text(good.to_string())).await.unwrap();
    let got = until_closed(&mut second).await;
    assert_eq!(got[0]["code"], "unauthenticated", "{got:#?}");
    // Signed for another drone.
    let (mut third, c3) = raw(&d.url()).await;
    let other = hello(c3["nonce"].as_str().unwrap(), "drone-8");
    third.send(Message::text(other.to_string())).await.unwrap();
    let got = until_closed(&mut third).await;
    assert_eq!(got[0]["code"], "unauthenticated", "{got:#?}");
    // On its own connection it opens the session.
    first.send(Message::text(good.to_string())).await.unwrap();
    let welcome = next_json(&mut first).await.unwrap();
    assert_eq!(welcome["type"], "welcome", "{welcome}");
    wait_until("alice connected", || {
        d.inbound
            .lock()
            .unwrap()
            .iter()
            .any(|m| matches!(m, Inbound::Connected { .. }))
    })
    .await;
    assert_eq!(d.inbound.lock().unwrap().len(), 1);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeats_must_be_signed_for_the_session_and_never_replayed() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let (mut ws, challenge) = raw(&d.url()).await;
    let nonce = Nonce::from_text(challenge["nonce"].as_str().unwrap()).unwrap();
    let vehicle = challenge["vehicle_id"].as_str().unwrap();
    let bytes = hello_bytes(&nonce, vehicle, "alice", None, false);
    let hello = json!({"type": "hello", "v": 1, "operator_id": "alice", "subscribe": false,
                       "signature": sign(&key(ALICE), &bytes)});
    ws.send(Message::text(hello.to_string())).await.unwrap();
    assert_eq!(next_json(&mut ws).await.unwrap()["type"], "welcome");
    let beat = |n: u64| {
        json!({"type": "heartbeat", "v": 1, "n": n,
               "signature": sign(&key(ALICE), &beat_bytes(&nonce, n, None))})
        .to_string()
    };
    ws.send(Message::text(beat(1))).await.unwrap();
    wait_until("the signed heartbeat", || d.heartbeats("alice") == 1).await;
    // The same heartbeat again (an attacker on the path replaying it).
    ws.send(Message::text(beat(1))).await.unwrap();
    let got = until_closed(&mut ws).await;
    assert_eq!(got[0]["code"], "unauthenticated", "{got:#?}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(d.heartbeats("alice"), 1);
    assert_eq!(d.handle.refused().session_signatures, 1);

    // An unsigned one injected into an authenticated session.
    let mut c = d.client("alice").await;
    c.send_text(r#"{"type":"heartbeat","v":1}"#.into())
        .await
        .unwrap();
    let closed = loop {
        match c.recv().await {
            Err(ClientError::Closed(reason)) => break reason,
            Ok(_) => continue,
            Err(e) => panic!("{e}"),
        }
    };
    assert!(closed.contains("unsigned"), "{closed}");
    assert_eq!(d.heartbeats("alice"), 1);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_browser_page_from_elsewhere_cannot_connect() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.allowed_origins = vec!["https://gcs.example".into()];
    let d = Daemon::start(cfg, accept_all).await;
    let with_origin = |origin: &str| {
        let mut request = d.url().into_client_request().unwrap();
        request
            .headers_mut()
            .insert("Origin", origin.parse().unwrap());
        request
    };
    let err = tokio_tungstenite::connect_async(with_origin("https://evil.example"))
        .await
        .unwrap_err();
    assert!(err.to_string().contains("403"), "{err}");
    assert_eq!(d.handle.refused().origins, 1);
    let (mut ws, _) = tokio_tungstenite::connect_async(with_origin("https://gcs.example"))
        .await
        .unwrap();
    let challenge = next_json(&mut ws).await.unwrap();
    assert_eq!(challenge["type"], "challenge");
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_flood_never_locks_out_the_operator() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.limits.max_pending_connections = 4;
    cfg.limits.max_pending_per_address = 4;
    let d = Daemon::start(cfg, accept_all).await;
    let mut alice = d.client("alice").await;
    let mut flood = Vec::new();
    for _ in 0..40 {
        if let Ok((ws, _)) = tokio_tungstenite::connect_async(d.url()).await {
            flood.push(ws);
        }
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let refused = d.handle.refused();
    assert!(refused.evicted >= 36, "{refused:?}");
    // The authenticated session was never a candidate for eviction, and a
    // new one still gets in.
    alice.heartbeat().await.unwrap();
    wait_until("alice's heartbeat", || d.heartbeats("alice") == 1).await;
    let mut bob = d.client("bob").await;
    let alice_signer = signer(dir.path(), "alice", ALICE);
    let r = bob
        .command(&signed(&alice_signer, 1, Action::Rtl), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    drop(flood);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_over_its_message_rate_is_closed_and_sessions_are_capped() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.limits.message_rate = 5.0;
    cfg.limits.message_burst = 10;
    cfg.limits.max_sessions = 2;
    let d = Daemon::start(cfg, accept_all).await;
    let mut c = d.client("alice").await;
    let mut closed = None;
    for _ in 0..40 {
        if let Err(e) = c.heartbeat().await {
            closed = Some(e.to_string());
            break;
        }
    }
    let reason = match closed {
        Some(r) => r,
        None => loop {
            match c.recv().await {
                Ok(ServerMessage::Error(e)) => assert_eq!(e.code, "rate_limited"),
                Ok(_) => continue,
                Err(e) => break e.to_string(),
            }
        },
    };
    assert!(reason.contains("messages at once"), "{reason}");
    assert_eq!(d.handle.refused().rate_limited, 1);
    // The burst's heartbeats were coalesced, not passed on one by one.
    assert!(d.heartbeats("alice") < 10, "{}", d.heartbeats("alice"));

    let _a = d.client("alice").await;
    let _b = d.client("bob").await;
    let hello = Hello {
        v: PROTOCOL_VERSION,
        operator_id: "alice".into(),
        last_seq: None,
        subscribe: false,
    };
    match Client::connect_signed(&d.url(), hello, &key(ALICE)).await {
        Err(ClientError::Refused { code, .. }) => assert_eq!(code, "busy"),
        other => panic!("a third session: {other:?}"),
    }
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeats_reach_the_executor_coalesced_per_operator() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let mut a1 = d.client("alice").await;
    let mut a2 = d.client("alice").await;
    let mut b = d.client("bob").await;
    let start = std::time::Instant::now();
    let mut sent = 0;
    while start.elapsed() < Duration::from_millis(1000) {
        a1.heartbeat().await.unwrap();
        a2.heartbeat().await.unwrap();
        sent += 2;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    b.heartbeat().await.unwrap();
    wait_until("bob's heartbeat", || d.heartbeats("bob") == 1).await;
    let alice = d.heartbeats("alice");
    // 200 ms apart at most: 5 or 6 in a second, of about 40 sent.
    assert!((4..=7).contains(&alice), "{alice} of {sent}");
    assert!(d.handle.refused().heartbeats_coalesced >= sent - 7);
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_observers_heartbeats_do_not_hold_the_lost_link_ladder() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let mut olga = d.client("olga").await;
    let mut bob = d.client("bob").await;
    for _ in 0..5 {
        olga.heartbeat().await.unwrap();
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    bob.heartbeat().await.unwrap();
    wait_until("bob's heartbeat", || d.heartbeats("bob") == 1).await;
    // The observer's session is open and its heartbeats were taken, but
    // none reached the executor: watching is not being able to take over.
    assert_eq!(d.heartbeats("olga"), 0);
    d.stop().await;
}
