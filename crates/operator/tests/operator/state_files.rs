//! State files that do not read back, and the abort lane.
//!
//! An unreadable event queue or replay file is moved aside at start, the
//! server starts anyway and the first thing a ground station hears is a
//! critical `state_file` alert naming it. A verified `abort` or `rtl` is
//! never refused for the disk, the audit log or back-pressure: with the
//! disk full (the real write path, `/dev/full`'s error) it reaches the
//! executor, is answered as accepted, and its audit lines appear, marked
//! late, once the disk has room again; a replay of it is still refused.
//! The counters live in the audit log's fsync'd bridge lines (`replay.json`
//! is a checkpoint): after a crash that left only those, a replay is still
//! refused, and when the audit log itself is lost every command signed
//! before the restart is.

use std::time::Duration;

use mxd_operator::audit::verify_audit;
use mxd_operator::client::Client;
use mxd_operator::events::Severity;
use mxd_operator::queue::EventQueue;
use mxd_operator::server::{Inbound, OperatorServer, unix_ms};
use mxd_operator::wire::{Hello, PROTOCOL_VERSION, ServerMessage};
use mxd_operator::{Action, OutboundEvent};
use serde_json::Value;

use crate::util::*;

async fn subscriber(url: &str, last_seq: Option<u64>) -> Client {
    Client::connect_signed(
        url,
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "alice".into(),
            last_seq,
            subscribe: true,
        },
        &key(ALICE),
    )
    .await
    .unwrap()
}

/// Every event a client is sent until it has been quiet for 300 ms.
async fn events(c: &mut Client) -> Vec<(u64, OutboundEvent)> {
    let mut out = Vec::new();
    while let Some(m) = c.recv_timeout(Duration::from_millis(300)).await.unwrap() {
        if let ServerMessage::Event(e) = m {
            out.push((e.seq, e.event));
        }
    }
    out
}

fn critical_state_file(events: &[(u64, OutboundEvent)]) -> Vec<String> {
    events
        .iter()
        .filter_map(|(_, e)| match e {
            OutboundEvent::Alert {
                severity: Severity::Critical,
                alert,
                message,
            } if alert == "state_file" => Some(message.clone()),
            _ => None,
        })
        .collect()
}

fn audit_lines(state: &std::path::Path) -> Vec<Value> {
    std::fs::read_to_string(state.join("audit.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flipped_byte_in_the_queue_is_alerted_and_numbering_stays_above_what_the_ground_saw() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    {
        let mut q = EventQueue::open(&state.join("queue"), Default::default()).unwrap();
        for n in 1..=40 {
            q.publish(
                n,
                OutboundEvent::StateChanged {
                    from: "A".into(),
                    to: format!("S{n}"),
                },
            )
            .unwrap();
        }
    }
    let path = state.join("queue/events.jsonl");
    let mut bytes = std::fs::read(&path).unwrap();
    let line_28: usize = bytes
        .split(|&b| b == b'\n')
        .take(27)
        .map(|l| l.len() + 1)
        .sum();
    bytes[line_28 + 4] ^= 0x01; // `"t":` → `"t";`
    std::fs::write(&path, bytes).unwrap();

    let d = Daemon::start(config(&state), accept_all).await;
    // The ground had seen everything up to 40.
    let mut c = subscriber(&d.url(), Some(40)).await;
    let got = events(&mut c).await;
    assert!(got.iter().all(|(seq, _)| *seq > 40), "{got:?}");
    let alerts = critical_state_file(&got);
    assert_eq!(alerts.len(), 1, "{got:?}");
    assert!(
        alerts[0].contains("events.jsonl") && alerts[0].contains("line 28"),
        "{}",
        alerts[0]
    );
    assert!(std::fs::read_dir(state.join("queue")).unwrap().any(|e| {
        e.unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with("events.corrupt-")
    }));
    // It runs: a command goes through.
    let alice = signer(dir.path(), "alice", ALICE);
    let mut cmd = d.client("alice").await;
    let r = cmd
        .command(&signed(&alice, 1, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreadable_replay_file_is_alerted_and_no_command_signed_before_the_loss_is_taken() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    std::fs::create_dir_all(&state).unwrap();
    std::fs::write(state.join("replay.json"), br#"{"alice";7}"#).unwrap();
    let alice = signer(dir.path(), "alice", ALICE);
    // Signed (and perhaps captured) before the daemon lost its counters.
    let captured = alice.sign_with(3, unix_ms() - 1_000, Action::Abort, "before");
    tokio::time::sleep(Duration::from_millis(5)).await;

    let d = Daemon::start(config(&state), accept_all).await;
    let mut c = subscriber(&d.url(), None).await;
    let alerts = critical_state_file(&events(&mut c).await);
    assert_eq!(alerts.len(), 1);
    assert!(alerts[0].contains("replay.json"), "{}", alerts[0]);
    let mut cmd = d.client("alice").await;
    let r = cmd.command(&captured, RESULT_TIMEOUT).await.unwrap();
    assert_eq!(r.code.as_deref(), Some("before_counter_reset"), "{r:?}");
    assert!(d.commands().is_empty());
    let r = cmd
        .command(&signed(&alice, 3, Action::Abort), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "signed after the loss: {r:?}");
    d.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_abort_on_a_full_disk_is_acted_on_answered_and_audited_late() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let cfg = config(&state);
    let disk = cfg.disk.clone();
    let d = Daemon::start(cfg, accept_all).await;
    let alice = signer(dir.path(), "alice", ALICE);
    let mut c = d.client("alice").await;
    let r = c
        .command(&signed(&alice, 1, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted());
    let lines_before = audit_lines(&state).len();

    disk.fill_after(0);
    // An ordinary command is refused: its counter could not be made durable.
    let r = c
        .command(&signed(&alice, 2, ack_bit()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(r.code.as_deref(), Some("not_persisted"), "{r:?}");
    let abort = signed(&alice, 3, Action::Abort);
    let r = c.command(&abort, RESULT_TIMEOUT).await.unwrap();
    assert!(r.accepted(), "the abort was refused: {r:?}");
    assert_eq!(r.audit_hash, None, "nothing could be written yet");
    assert_eq!(d.commands().last().unwrap().action(), &Action::Abort);
    // A replay of it is refused, disk or no disk.
    let r = c.command(&abort, RESULT_TIMEOUT).await.unwrap();
    assert_eq!(r.code.as_deref(), Some("replayed"), "{r:?}");
    assert_eq!(d.commands().len(), 2);
    assert_eq!(
        audit_lines(&state).len(),
        lines_before,
        "the disk took nothing"
    );

    disk.heal();
    let abort_lines = || {
        audit_lines(&state)
            .into_iter()
            .filter(|l| l["command"]["kind"] == "abort" && l["accepted"] == true)
            .collect::<Vec<_>>()
    };
    wait_until("the abort's audit lines", || abort_lines().len() == 2).await;
    let lines = abort_lines();
    assert_eq!(lines[0]["stage"], "bridge");
    assert_eq!(lines[1]["stage"], "executor");
    for l in &lines {
        assert!(l["late"]["written_ms"].as_u64().is_some(), "{l}");
        assert!(
            l["late"]["first_error"]
                .as_str()
                .unwrap()
                .contains("No space left"),
            "{l}"
        );
    }
    d.stop().await;
    verify_audit(&state.join("audit.jsonl")).expect("the chain holds with late lines");
    let replay: Value =
        serde_json::from_slice(&std::fs::read(state.join("replay.json")).unwrap()).unwrap();
    assert_eq!(replay["alice"], 3, "the counter was written late too");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_abort_is_never_busy() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(&dir.path().join("state"));
    cfg.max_pending_commands = 1;
    // An executor that never decides: every command stays pending.
    let (handle, mut inbound) = OperatorServer::start(cfg).await.unwrap();
    let seen = tokio::spawn(async move {
        let mut actions = Vec::new();
        while let Some(i) = inbound.recv().await {
            if let Inbound::Command(c) = i {
                actions.push(c.action().clone());
            }
        }
        actions
    });
    let alice = signer(dir.path(), "alice", ALICE);
    let mut c = Client::connect_signed(
        &handle.url(),
        Hello {
            v: PROTOCOL_VERSION,
            operator_id: "alice".into(),
            last_seq: None,
            subscribe: false,
        },
        &key(ALICE),
    )
    .await
    .unwrap();
    let short = Duration::from_millis(300);
    c.send(&mxd_operator::wire::ClientMessage::Command(signed(
        &alice,
        1,
        launch(),
    )))
    .await
    .unwrap();
    let r = c
        .command(&signed(&alice, 2, ack_bit()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(r.code.as_deref(), Some("busy"), "{r:?}");
    for (counter, action) in [(3, Action::Abort), (4, Action::Rtl)] {
        c.send(&mxd_operator::wire::ClientMessage::Command(signed(
            &alice, counter, action,
        )))
        .await
        .unwrap();
        assert!(
            c.recv_timeout(short).await.unwrap().is_none(),
            "a safety command was answered by the bridge (refused)"
        );
    }
    handle.shutdown().await;
    drop(handle);
    let actions = seen.await.unwrap();
    assert_eq!(actions, [launch(), Action::Abort, Action::Rtl]);
}

/// What a crash leaves: every audit line fsync'd, `replay.json` (the
/// checkpoint, written at start, at a new audit segment and at shutdown)
/// missing or old.
fn crash_state(state: &std::path::Path) {
    let _ = std::fs::remove_file(state.join("replay.json"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replay_after_a_crash_is_refused_from_the_counters_the_audit_log_holds() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let alice = signer(dir.path(), "alice", ALICE);
    let bob = signer(dir.path(), "bob", BOB);
    let d = Daemon::start(config(&state), accept_all).await;
    let mut c = d.client("alice").await;
    let launch_ten = signed(&alice, 10, launch());
    let abort_eleven = signed(&alice, 11, Action::Abort);
    let rtl_bob = signed(&bob, 4, Action::Rtl);
    for command in [&launch_ten, &abort_eleven, &rtl_bob] {
        let r = c.command(command, RESULT_TIMEOUT).await.unwrap();
        assert!(r.accepted(), "{r:?}");
    }
    assert!(
        !state.join("replay.json").exists(),
        "no command waits for replay.json: the audit line is the counter's record"
    );
    c.close().await;
    d.stop().await;
    crash_state(&state);

    let d = Daemon::start(config(&state), accept_all).await;
    let mut c = d.client("alice").await;
    for command in [&launch_ten, &abort_eleven, &rtl_bob] {
        let r = c.command(command, RESULT_TIMEOUT).await.unwrap();
        assert_eq!(r.code.as_deref(), Some("replayed"), "{r:?}");
    }
    let r = c
        .command(&signed(&alice, 11, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(r.code.as_deref(), Some("replayed"), "a fresh 11: {r:?}");
    assert!(
        d.commands().is_empty(),
        "nothing replayed reached the executor"
    );
    let r = c
        .command(&signed(&alice, 12, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "{r:?}");
    d.stop().await;
    let replay: Value =
        serde_json::from_slice(&std::fs::read(state.join("replay.json")).unwrap()).unwrap();
    assert_eq!(replay["alice"], 12, "{replay}");
    assert_eq!(replay["bob"], 4, "{replay}");
    verify_audit(&state.join("audit.jsonl")).expect("the chain holds across the crash");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crash_and_a_broken_audit_log_fence_every_command_signed_before_the_restart() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let alice = signer(dir.path(), "alice", ALICE);
    let d = Daemon::start(config(&state), accept_all).await;
    let mut c = d.client("alice").await;
    let launch_five = signed(&alice, 5, launch());
    let r = c.command(&launch_five, RESULT_TIMEOUT).await.unwrap();
    assert!(r.accepted(), "{r:?}");
    c.close().await;
    d.stop().await;
    crash_state(&state);
    // The audit log, the counters' journal, does not verify either.
    let path = state.join("audit.jsonl");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[20] ^= 0x01;
    std::fs::write(&path, bytes).unwrap();
    tokio::time::sleep(Duration::from_millis(5)).await;

    let d = Daemon::start(config(&state), accept_all).await;
    tokio::time::sleep(Duration::from_millis(5)).await;
    let mut c = d.client("alice").await;
    let r = c.command(&launch_five, RESULT_TIMEOUT).await.unwrap();
    assert_eq!(r.code.as_deref(), Some("before_counter_reset"), "{r:?}");
    assert!(d.commands().is_empty());
    let r = c
        .command(&signed(&alice, 1, launch()), RESULT_TIMEOUT)
        .await
        .unwrap();
    assert!(r.accepted(), "signed after the restart: {r:?}");
    d.stop().await;
}
