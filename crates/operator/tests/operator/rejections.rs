//! Every way a command is refused: each gets a reason back, reaches no
//! `Inbound`, moves no counter, and is audited as refused.

use mxd_operator::Action;
use mxd_operator::audit::verify_audit;
use mxd_operator::client::{Client, ClientError};
use mxd_operator::server::unix_ms;
use mxd_operator::wire::{CommandResult, Hello, PROTOCOL_VERSION, ServerMessage};
use serde_json::Value;

use crate::util::*;

fn audit_lines(d: &Daemon) -> Vec<Value> {
    std::fs::read_to_string(d.state_dir.join("audit.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn assert_rejected(r: &CommandResult, code: &str) {
    assert!(!r.accepted(), "accepted: {r:?}");
    assert_eq!(r.code.as_deref(), Some(code), "{r:?}");
    assert!(!r.reason.is_empty());
}

/// After a refusal, a valid command with a *lower* counter than the
/// refused one is still accepted: the refusal moved nothing.
async fn nothing_changed(
    d: &Daemon,
    c: &mut Client,
    alice: &mxd_operator::client::Signer,
    counter: u64,
) {
    let before = d.commands().len();
    let r = c
        .command(&signed(alice, counter, Action::Rtl), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    assert_eq!(d.commands().len(), before + 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_operator_bad_signatures_and_tampered_fields_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let alice = signer(dir.path(), "alice", ALICE);
    let mallory = signer(dir.path(), "mallory", MALLORY);
    let alice_with_bobs_key = signer(dir.path(), "alice", BOB);
    let mut c = d.client("alice").await;

    let r = c
        .command(&signed(&mallory, 100, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert_rejected(&r, "unknown_operator");
    assert!(r.reason.contains("mallory"), "{}", r.reason);

    let r = c
        .command(&signed(&alice_with_bobs_key, 100, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert_rejected(&r, "bad_signature");

    // Alice's valid signature, then the operator id changed to Bob's.
    let mut as_bob = signed(&alice, 100, launch());
    as_bob.operator_id = "bob".into();
    let r = c.command(&as_bob, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "bad_signature");

    // Alice's valid signature over launch, the action changed to abort.
    let mut changed = signed(&alice, 100, launch());
    changed.action = Action::Abort;
    let r = c.command(&changed, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "bad_signature");

    // ... the argument changed.
    let mut changed = signed(&alice, 100, Action::OverrideBattery { floor_pct: 20.0 });
    changed.action = Action::OverrideBattery { floor_pct: 5.0 };
    let r = c.command(&changed, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "bad_signature");

    // ... the rationale, the counter, the time stamp changed.
    for tamper in [
        |c: &mut mxd_operator::SignedCommand| c.rationale.push('!'),
        |c: &mut mxd_operator::SignedCommand| c.counter += 1,
        |c: &mut mxd_operator::SignedCommand| c.timestamp_ms -= 1,
    ] {
        let mut changed = signed(&alice, 100, launch());
        tamper(&mut changed);
        let r = c.command(&changed, RESULT_TIMEOUT).await.unwrap();
        assert_rejected(&r, "bad_signature");
    }

    let mut garbage = signed(&alice, 100, launch());
    garbage.signature = "not base64!".into();
    let r = c.command(&garbage, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "bad_signature");

    assert!(
        d.commands().is_empty(),
        "a refused command reached the executor"
    );
    nothing_changed(&d, &mut c, &alice, 50).await;

    // Anyone can send these, so none costs an audit line of its own: they
    // are counted, and summarised in one line per interval (at the stop here).
    let lines = audit_lines(&d);
    assert!(lines.iter().all(|l| l["accepted"] != false), "{lines:#?}");
    assert_eq!(d.handle.refused().commands, 9);
    let state_dir = d.state_dir.clone();
    d.stop().await;
    let lines: Vec<Value> = std::fs::read_to_string(state_dir.join("audit.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let refused: Vec<&Value> = lines.iter().filter(|l| l["accepted"] == false).collect();
    assert_eq!(refused.len(), 1, "{lines:#?}");
    assert_eq!(refused[0]["code"], "refused_summary");
    assert!(
        refused[0]["reason"]
            .as_str()
            .unwrap()
            .contains("commands=9"),
        "{refused:#?}"
    );
    verify_audit(&state_dir.join("audit.jsonl")).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replays_and_old_counters_are_refused_even_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let alice = signer(dir.path(), "alice", ALICE);
    let bob = signer(dir.path(), "bob", BOB);
    let d = Daemon::start(config(&state), accept_all).await;
    let mut c = d.client("alice").await;

    let launch_ten = signed(&alice, 10, launch());
    let r = c.command(&launch_ten, RESULT_TIMEOUT).await.unwrap();
    assert!(r.accepted(), "{r:?}");
    let r = c.command(&launch_ten, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "replayed");
    assert!(r.reason.contains("10"), "{}", r.reason);
    let r = c
        .command(&signed(&alice, 9, Action::Abort), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert_rejected(&r, "replayed");
    // Counters are per operator: Bob's 1 is fine.
    let r = c
        .command(&signed(&bob, 1, Action::Rtl), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    assert_eq!(d.commands().len(), 2);
    let lines = audit_lines(&d);
    assert!(
        lines
            .iter()
            .any(|l| l["counter"] == 10 && l["code"] == "replayed" && l["accepted"] == false),
        "{lines:#?}"
    );
    c.close().await;
    d.stop().await;

    // A restart must not reopen counter 10: the state was fsync'd.
    let d = Daemon::start(config(&state), accept_all).await;
    let mut c = d.client("alice").await;
    let fresh_ten = signed(&alice, 10, launch());
    let r = c.command(&fresh_ten, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "replayed");
    let r = c.command(&launch_ten, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "replayed");
    assert!(d.commands().is_empty());
    nothing_changed(&d, &mut c, &alice, 11).await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_future_and_invalid_commands_are_refused_without_using_their_counter() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let alice = signer(dir.path(), "alice", ALICE);
    let mut c = d.client("alice").await;

    let stale = alice.sign_with(100, unix_ms() - 31_000, launch(), "late");
    let r = c.command(&stale, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "stale");
    let future = alice.sign_with(100, unix_ms() + 6_000, launch(), "early");
    let r = c.command(&future, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "from_the_future");
    let r = c
        .command(
            &signed(&alice, 100, Action::OverrideBattery { floor_pct: 150.0 }),
            RESULT_TIMEOUT,
        )
        .await
        .unwrap();
    assert_rejected(&r, "invalid_argument");
    assert!(r.reason.contains("floor_pct"), "{}", r.reason);
    let blank = alice.sign_with(100, unix_ms(), launch(), "  ");
    let r = c.command(&blank, RESULT_TIMEOUT).await.unwrap();
    assert_rejected(&r, "invalid_argument");
    assert!(d.commands().is_empty());
    nothing_changed(&d, &mut c, &alice, 1).await;
    d.stop().await;
}

async fn expect_error(c: &mut Client, code: &str) -> String {
    loop {
        match c.recv_timeout(RESULT_TIMEOUT).await.unwrap() {
            Some(ServerMessage::Error(e)) => {
                assert_eq!(e.code, code, "{e:?}");
                return e.reason;
            }
            Some(_) => continue,
            None => panic!("no {code} error"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_unknown_version_and_oversize_messages_get_an_error_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.policy.max_message_bytes = 1024;
    let d = Daemon::start(cfg, accept_all).await;
    let alice = signer(dir.path(), "alice", ALICE);
    let mut c = d.client("alice").await;

    c.send_text("{\"type\":\"command\",".into()).await.unwrap();
    expect_error(&mut c, "malformed").await;
    c.send_text("[1,2,3]".into()).await.unwrap();
    expect_error(&mut c, "malformed").await;

    let mut v2 = serde_json::to_value(mxd_operator::wire::ClientMessage::Command(signed(
        &alice,
        100,
        launch(),
    )))
    .unwrap();
    v2["v"] = 2.into();
    c.send_text(v2.to_string()).await.unwrap();
    let reason = expect_error(&mut c, "unsupported_version").await;
    assert!(reason.contains('2'), "{reason}");

    // A well-formed, correctly signed command with an unknown field.
    let mut extra = serde_json::to_value(mxd_operator::wire::ClientMessage::Command(signed(
        &alice,
        100,
        launch(),
    )))
    .unwrap();
    extra["priority"] = "high".into();
    c.send_text(extra.to_string()).await.unwrap();
    expect_error(&mut c, "malformed").await;

    // Over the limit (checked before parsing: this is not even JSON).
    c.send_text("x".repeat(1025)).await.unwrap();
    let reason = expect_error(&mut c, "oversize").await;
    assert!(
        reason.contains("1025") && reason.contains("1024"),
        "{reason}"
    );
    // A signed command padded over the limit.
    let big = alice.sign_with(100, unix_ms(), launch(), &"r".repeat(1100));
    c.send(&mxd_operator::wire::ClientMessage::Command(big))
        .await
        .unwrap();
    expect_error(&mut c, "oversize").await;

    // The connection is still good and none of that reached the executor.
    c.heartbeat().await.unwrap();
    wait_until("the heartbeat", || d.heartbeats("alice") == 1).await;
    assert!(d.commands().is_empty());
    nothing_changed(&d, &mut c, &alice, 1).await;

    // Far beyond the transport's own limit the connection is closed.
    let _ = c.send_text("y".repeat(200_000)).await;
    let closed = loop {
        match c.recv().await {
            Err(ClientError::Closed(reason)) => break reason,
            Ok(_) => continue,
            Err(e) => panic!("{e}"),
        }
    };
    assert!(closed.contains("limit"), "{closed}");
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hello_from_an_unknown_operator_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let err = Client::connect(
        &d.url(),
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "mallory".into(),
            last_seq: None,
            subscribe: true,
        },
    )
    .await
    .unwrap_err();
    // Signed or not, known or not: one answer, which confirms no id.
    let unsigned = match err {
        ClientError::Refused { code, reason } => {
            assert_eq!(code, "unauthenticated");
            reason
        }
        other => panic!("{other}"),
    };
    let signed_by_mallory = Client::connect_signed(
        &d.url(),
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "mallory".into(),
            last_seq: None,
            subscribe: true,
        },
        &key(MALLORY),
    )
    .await
    .unwrap_err();
    let alice_unsigned = Client::connect(
        &d.url(),
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "alice".into(),
            last_seq: None,
            subscribe: true,
        },
    )
    .await
    .unwrap_err();
    for other in [signed_by_mallory, alice_unsigned] {
        match other {
            ClientError::Refused { code, reason } => {
                assert_eq!((code.as_str(), &reason), ("unauthenticated", &unsigned));
            }
            other => panic!("{other}"),
        }
    }
    // The hub takes hellos in order: had Mallory's counted, it would be first.
    let _alice = d.client("alice").await;
    wait_until("alice's connection", || {
        !d.inbound.lock().unwrap().is_empty()
    })
    .await;
    let first = d.inbound.lock().unwrap()[0].clone();
    assert!(
        matches!(&first, mxd_operator::Inbound::Connected { operator_id, .. } if operator_id == "alice"),
        "{first:?}"
    );
    d.stop().await;
}
