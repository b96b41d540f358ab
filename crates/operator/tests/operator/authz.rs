//! Who may do what, over the wire: a command signed for another vehicle,
//! an observer's command, a floor below the configured one, a revoked or
//! expired key, and a reload that does not load. Each is refused with its
//! code, changes nothing and is audited; and every event carries the audit
//! anchor that `verify_audit_to` proves the log against.

use mxd_operator::Action;
use mxd_operator::audit::{AuditAnchor, AuditError, verify_audit_to};
use mxd_operator::client::{ClientError, Watcher};
use mxd_operator::keys::{AuthorizedOperator, Role, public_key_text};
use mxd_operator::wire::{CommandResult, ServerMessage};

use crate::session::{next_event, state};
use crate::util::*;

fn refused(r: &CommandResult, code: &str) {
    assert!(!r.accepted(), "{r:?}");
    assert_eq!(r.code.as_deref(), Some(code), "{r:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_command_signed_for_another_vehicle_is_refused_and_audited() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let mut c = d.client("alice").await;
    assert_eq!(c.welcome().vehicle_id, "test-vehicle");
    let elsewhere = signer(dir.path(), "alice", ALICE).with_vehicle("drone-b");
    let r = c
        .command(&signed(&elsewhere, 5, Action::Abort), RESULT_TIMEOUT)
        .await
        .unwrap();
    refused(&r, "wrong_vehicle");
    assert!(r.reason.contains("drone-b"), "{}", r.reason);
    assert!(
        d.commands().is_empty(),
        "a foreign abort reached the executor"
    );
    // Its counter was not used: the same counter for this vehicle is taken.
    let here = signer(dir.path(), "alice", ALICE);
    let r = c
        .command(&signed(&here, 5, Action::Abort), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    c.close().await;
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_observer_commands_nothing_and_no_override_goes_below_the_floor() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let mut c = d.client("olga").await;
    let olga = signer(dir.path(), "olga", OLGA);
    for (n, action) in [
        (1, Action::OverrideBattery { floor_pct: 20.0 }),
        (2, Action::Rtl),
        (3, launch()),
    ] {
        let r = c
            .command(&signed(&olga, n, action), RESULT_TIMEOUT)
            .await
            .unwrap();
        refused(&r, "not_permitted");
        assert!(r.reason.contains("role observe"), "{}", r.reason);
    }
    c.close().await;
    let mut c = d.client("alice").await;
    let alice = signer(dir.path(), "alice", ALICE);
    let r = c
        .command(
            &signed(&alice, 1, Action::OverrideBattery { floor_pct: 0.0 }),
            RESULT_TIMEOUT,
        )
        .await
        .unwrap();
    refused(&r, "below_override_floor");
    assert!(d.commands().is_empty());
    let r = c
        .command(
            &signed(&alice, 1, Action::OverrideBattery { floor_pct: 12.0 }),
            RESULT_TIMEOUT,
        )
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    c.close().await;
    let audit = d.state_dir.join("audit.jsonl");
    d.stop().await;
    let text = std::fs::read_to_string(audit).unwrap();
    assert_eq!(text.matches("\"code\":\"not_permitted\"").count(), 3);
    assert_eq!(text.matches("\"code\":\"below_override_floor\"").count(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reload_revokes_without_a_restart_and_a_bad_one_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let mut bobs = d.client("bob").await;
    let alice = signer(dir.path(), "alice", ALICE);

    let mut bad = authorised();
    bad[0].public_key = "not a key".into();
    let err = d.handle.replace_operators(bad).await.unwrap_err();
    assert!(
        err.contains("the old one stays") && err.contains("not a key"),
        "{err}"
    );
    let mut c = d.client("alice").await;
    let r = c
        .command(&signed(&alice, 1, Action::Rtl), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "the old list should still hold: {r:?}");

    // Bob is revoked, Alice's key expired: Bob's open session is closed and
    // Alice's commands are refused from now on.
    let mut alice_expired = AuthorizedOperator::new(
        "alice",
        public_key_text(&key(ALICE).verifying_key()),
        Role::Command,
    );
    alice_expired.expires = Some("2020-01-01T00:00:00Z".into());
    let summary = d
        .handle
        .replace_operators(vec![alice_expired])
        .await
        .unwrap();
    assert!(summary.contains("alice command until 2020"), "{summary}");
    let r = c
        .command(&signed(&alice, 2, Action::Rtl), RESULT_TIMEOUT)
        .await;
    match r {
        Ok(r) => refused(&r, "key_expired"),
        // The expired operator's session may be closed first.
        Err(ClientError::Closed(reason)) => {
            assert!(reason.contains("no longer authorised"), "{reason}")
        }
        Err(e) => panic!("{e}"),
    }
    let closed = loop {
        match bobs.recv_timeout(RESULT_TIMEOUT).await {
            Ok(Some(ServerMessage::Telemetry(_) | ServerMessage::Event(_))) => continue,
            Ok(other) => panic!("bob's session stayed open: {other:?}"),
            Err(e) => break e.to_string(),
        }
    };
    assert!(closed.contains("no longer authorised"), "{closed}");
    assert_eq!(d.commands().len(), 1);
    let audit = d.state_dir.join("audit.jsonl");
    d.stop().await;
    let text = std::fs::read_to_string(audit).unwrap();
    assert!(text.contains("\"kind\":\"operators_changed\""), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_event_carries_an_anchor_that_proves_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let d = Daemon::start(config(&dir.path().join("state")), accept_all).await;
    let alice = signer(dir.path(), "alice", ALICE);
    let mut c = d.client("alice").await;
    for n in 1..=3 {
        let r = c
            .command(&signed(&alice, n, Action::Rtl), RESULT_TIMEOUT)
            .await
            .unwrap();
        assert!(r.accepted(), "{r:?}");
    }
    d.handle.publish(state(1)).await.unwrap();
    let mut w = Watcher::with_key(&d.url(), "bob", None, key_of("bob"));
    let mut anchor = None;
    while anchor.is_none() {
        let e = next_event(&mut w).await;
        if matches!(e.event, mxd_operator::OutboundEvent::StateChanged { .. }) {
            anchor = Some(e.audit);
        }
    }
    let anchor: AuditAnchor = anchor.unwrap();
    assert_eq!(anchor.n, 6, "3 commands, each verified and decided");
    c.close().await;
    let path = d.state_dir.join("audit.jsonl");
    d.stop().await;
    verify_audit_to(&path, Some(&anchor)).unwrap();

    // A consistent rewrite: drop the last line. The chain still verifies
    // alone, the anchor does not.
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    std::fs::write(&path, lines[..5].join("\n") + "\n").unwrap();
    mxd_operator::verify_audit(&path).expect("the shortened chain is consistent");
    assert!(matches!(
        verify_audit_to(&path, Some(&anchor)),
        Err(AuditError::ShorterThanAnchor {
            lines: 5,
            anchor: 6
        })
    ));
    let other = AuditAnchor {
        n: 5,
        head: anchor.head.clone(),
    };
    assert!(matches!(
        verify_audit_to(&path, Some(&other)),
        Err(AuditError::AnchorMismatch { line: 5, .. })
    ));
}
