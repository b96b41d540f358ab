//! Property tests of delivery: random publish / deliver / ack / disconnect
//! / restart (and torn-write) sequences, first on the queue alone, then
//! through the whole server over loopback. Delivered == published, no gap,
//! no duplicate; every refused event is counted in an `overflow` event.
//! The seed is fixed (20261213) unless `PROPTEST_RNG_SEED` says otherwise.

use std::fs::OpenOptions;
use std::io::Write;
use std::path::Path;

use mxd_operator::client::{WatchItem, Watcher};
use mxd_operator::events::OutboundEvent;
use mxd_operator::queue::{EventQueue, PublishError, QueueConfig};
use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence, RngSeed, TestRunner};

use crate::session::{next_event, state};
use crate::util::*;

const SEED: u64 = 20261213;

fn runner(cases: Option<u32>) -> TestRunner {
    let mut config = Config {
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource(
            "proptest-regressions",
        ))),
        ..Config::default()
    };
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        config.rng_seed = RngSeed::Fixed(SEED);
    }
    if let Some(cases) = cases {
        config.cases = cases;
    }
    TestRunner::new(config)
}

/// Files for logic tests: on tmpfs when there is one (fsync is then free;
/// durability across a restart is what reopening the files shows).
fn scratch() -> tempfile::TempDir {
    if Path::new("/dev/shm").is_dir() {
        tempfile::tempdir_in("/dev/shm").unwrap()
    } else {
        tempfile::tempdir().unwrap()
    }
}

#[derive(Clone, Debug)]
enum QueueOp {
    Publish,
    /// The client takes up to this many events.
    Deliver(usize),
    Ack,
    /// Drop the queue and reopen it.
    Restart,
    /// A crash in the middle of an append, then a restart.
    TornRestart,
}

fn queue_op() -> impl Strategy<Value = QueueOp> {
    prop_oneof![
        6 => Just(QueueOp::Publish),
        4 => (1usize..6).prop_map(QueueOp::Deliver),
        3 => Just(QueueOp::Ack),
        1 => Just(QueueOp::Restart),
        1 => Just(QueueOp::TornRestart),
    ]
}

fn check_queue(ops: &[QueueOp]) -> Result<(), TestCaseError> {
    let dir = scratch();
    let config = QueueConfig {
        capacity: 6,
        compact_after: 3,
    };
    let open = || EventQueue::open(dir.path(), config).unwrap();
    let mut q = open();
    let mut published = Vec::new();
    let mut refused = 0u64;
    let mut delivered: Vec<(u64, OutboundEvent)> = Vec::new();
    let mut cursor = 0u64;
    let deliver = |q: &EventQueue, n: usize, cursor: &mut u64, delivered: &mut Vec<_>| {
        for e in q.events_after(*cursor).take(n) {
            delivered.push((e.seq, e.event.clone()));
            *cursor = e.seq;
        }
    };
    for op in ops {
        match op {
            QueueOp::Publish => {
                let event = state(published.len() as u64 + refused + 1);
                match q.publish(0, event.clone()) {
                    Ok(_) => published.push(event),
                    Err(PublishError::Full { .. }) => refused += 1,
                    Err(e) => return Err(TestCaseError::fail(e.to_string())),
                }
            }
            QueueOp::Deliver(n) => deliver(&q, *n, &mut cursor, &mut delivered),
            QueueOp::Ack => q.ack(cursor, 0).unwrap(),
            QueueOp::Restart => {
                drop(q);
                q = open();
            }
            QueueOp::TornRestart => {
                drop(q);
                let mut f = OpenOptions::new()
                    .append(true)
                    .open(dir.path().join("events.jsonl"))
                    .unwrap();
                f.write_all(br#"{"t":"event","seq":"#).unwrap();
                drop(f);
                q = open();
            }
        }
    }
    // Drain: deliver and acknowledge until nothing is held or pending.
    for _ in 0..100 {
        deliver(&q, usize::MAX, &mut cursor, &mut delivered);
        q.ack(cursor, 0).unwrap();
        if q.is_empty() && q.refused_pending().is_none() {
            break;
        }
    }
    prop_assert!(q.is_empty() && q.refused_pending().is_none());
    let seqs: Vec<u64> = delivered.iter().map(|(s, _)| *s).collect();
    let want: Vec<u64> = (1..=delivered.len() as u64).collect();
    prop_assert_eq!(seqs, want, "gaps or duplicates");
    let mut reported = 0;
    let mut real = Vec::new();
    for (_, e) in delivered {
        match e {
            OutboundEvent::Overflow { refused, .. } => reported += refused,
            other => real.push(other),
        }
    }
    prop_assert_eq!(real, published);
    prop_assert_eq!(reported, refused, "a refused event was not reported");
    Ok(())
}

#[test]
fn the_queue_delivers_every_event_once_in_order_across_restarts_and_overflow() {
    runner(None)
        .run(&proptest::collection::vec(queue_op(), 1..80), |ops| {
            check_queue(&ops)
        })
        .unwrap();
}

#[derive(Clone, Debug)]
enum SessionOp {
    Publish(u8),
    Receive(u8),
    Disconnect,
    Restart,
}

fn session_op() -> impl Strategy<Value = SessionOp> {
    prop_oneof![
        5 => (1u8..4).prop_map(SessionOp::Publish),
        4 => (1u8..5).prop_map(SessionOp::Receive),
        2 => Just(SessionOp::Disconnect),
        1 => Just(SessionOp::Restart),
    ]
}

async fn check_session(ops: Vec<SessionOp>) -> Result<(), TestCaseError> {
    let dir = scratch();
    let state_dir = dir.path().join("state");
    let mut cfg = config(&state_dir);
    cfg.window = 4;
    let mut d = Daemon::start(cfg.clone(), accept_all).await;
    let mut w = Watcher::with_key(&d.url(), "alice", None, key(ALICE));
    let mut published = 0u64;
    let mut got = Vec::new();
    for op in ops {
        match op {
            SessionOp::Publish(n) => {
                for _ in 0..n {
                    published += 1;
                    d.handle.publish(state(published)).await.unwrap();
                }
            }
            SessionOp::Receive(n) => {
                let outstanding = published - got.len() as u64;
                for _ in 0..u64::from(n).min(outstanding) {
                    got.push(next_event(&mut w).await.seq);
                }
            }
            SessionOp::Disconnect => w.disconnect(),
            SessionOp::Restart => {
                d.stop().await;
                d = Daemon::start(cfg.clone(), accept_all).await;
                // The client keeps what it has processed, as a real one would.
                w = Watcher::with_key(&d.url(), "alice", w.last_seq(), key(ALICE));
            }
        }
    }
    while (got.len() as u64) < published {
        got.push(next_event(&mut w).await.seq);
    }
    // Nothing more may come.
    if w.is_connected() {
        let extra = tokio::time::timeout(std::time::Duration::from_millis(50), w.next()).await;
        if let Ok(Ok(WatchItem::Event(e))) = extra {
            return Err(TestCaseError::fail(format!("an extra event {e:?}")));
        }
    }
    d.stop().await;
    prop_assert_eq!(got, (1..=published).collect::<Vec<_>>());
    prop_assert_eq!(w.duplicates, 0);
    Ok(())
}

#[test]
fn the_server_delivers_every_event_once_in_order_across_drops_and_restarts() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    // Each case runs servers on real sockets; a few dozen cover the moves.
    runner(Some(24))
        .run(&proptest::collection::vec(session_op(), 1..30), |ops| {
            rt.block_on(check_session(ops))
        })
        .unwrap();
}
