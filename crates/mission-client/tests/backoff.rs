//! The push's retry rules in virtual time (paused tokio, no sockets): the
//! delivery is a script of outcomes, the files are real.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mxd_core::retry::RetryPolicy;
use mxd_core::time::MonoTime;
use mxd_mission_client::push::{
    Acknowledged, BoxFuture, Deliver, PendingDiff, PushError, PushEvent, Pusher,
};
use mxd_mission_client::{DiffReceipt, MapObjectsDiff};

/// Answers each delivery with the next scripted outcome and notes when it
/// was asked.
#[derive(Clone, Default)]
struct Script {
    outcomes: Arc<Mutex<VecDeque<Result<(), PushError>>>>,
    asked_at: Arc<Mutex<Vec<tokio::time::Instant>>>,
}

impl Script {
    fn new(outcomes: impl IntoIterator<Item = Result<(), PushError>>) -> Script {
        Script {
            outcomes: Arc::new(Mutex::new(outcomes.into_iter().collect())),
            ..Script::default()
        }
    }
}

fn down() -> PushError {
    PushError::Unreachable {
        url: "http://ground/".into(),
        reason: "connection refused".into(),
    }
}

impl Deliver for Script {
    fn deliver<'a>(
        &'a self,
        diff: &'a PendingDiff,
    ) -> BoxFuture<'a, Result<Acknowledged, PushError>> {
        self.asked_at
            .lock()
            .unwrap()
            .push(tokio::time::Instant::now());
        let next = self
            .outcomes
            .lock()
            .unwrap()
            .pop_front()
            .unwrap_or(Err(down()));
        Box::pin(async move {
            next.map(|()| Acknowledged {
                receipt: DiffReceipt {
                    idempotency_key: diff.key.clone(),
                    mission_id: diff.mission_id.clone(),
                    created: 0,
                    updated: 0,
                    stale: 0,
                    applied_unix_ms: 0,
                },
                replayed: false,
            })
        })
    }
}

fn diff(key: &str) -> MapObjectsDiff {
    MapObjectsDiff {
        format: "mxd-map-objects-diff".into(),
        version: 1,
        idempotency_key: key.into(),
        mission_id: "m".into(),
        created_unix_ms: 0,
        objects: Vec::new(),
    }
}

fn policy() -> RetryPolicy {
    RetryPolicy {
        base: Duration::from_secs(2),
        factor: 2.0,
        cap: Duration::from_secs(5),
        max_attempts: 5,
        jitter_pct: 0,
    }
}

async fn pusher(dir: &tempfile::TempDir, policy: RetryPolicy, script: Script) -> Pusher<Script> {
    Pusher::open(
        dir.path().join("pending"),
        dir.path().join("rejected"),
        policy,
        script,
    )
    .await
    .unwrap()
    .0
}

fn offsets_s(script: &Script, start: tokio::time::Instant) -> Vec<u64> {
    script
        .asked_at
        .lock()
        .unwrap()
        .iter()
        .map(|t| t.duration_since(start).as_secs())
        .collect()
}

#[tokio::test(start_paused = true)]
async fn retries_back_off_exponentially_up_to_the_cap_then_give_up_for_good() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script::new([]);
    let p = pusher(&dir, policy(), script.clone()).await;
    let start = tokio::time::Instant::now();
    let (_, first) = p.push(diff("k")).await;
    assert!(matches!(
        first,
        Some(PushEvent::RetryScheduled { attempts: 1, .. })
    ));
    let events = p.run_until_settled().await;
    // Waits of 2, 4, 5 (capped), 5 seconds between five attempts.
    assert_eq!(offsets_s(&script, start), [0, 2, 6, 11, 16]);
    assert!(
        matches!(events.last(), Some(PushEvent::GaveUp { attempts: 5, .. })),
        "{events:?}"
    );
    assert_eq!(p.next_attempt_at(), None);
    // An hour later nothing more has been tried, and the diff is still kept.
    tokio::time::sleep(Duration::from_secs(3_600)).await;
    assert!(p.retry_due().await.is_empty());
    assert_eq!(script.asked_at.lock().unwrap().len(), 5);
    assert!(p.pending_path("k").exists());
    assert!(p.status()[0].gave_up);
}

#[tokio::test(start_paused = true)]
async fn a_retry_that_succeeds_removes_the_pending_file() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script::new([Err(down()), Err(down()), Ok(())]);
    let p = pusher(&dir, policy(), script.clone()).await;
    let start = tokio::time::Instant::now();
    p.push(diff("k")).await;
    assert!(p.pending_path("k").exists());
    let events = p.run_until_settled().await;
    assert!(
        matches!(
            events.last(),
            Some(PushEvent::Delivered { attempts: 3, .. })
        ),
        "{events:?}"
    );
    assert_eq!(offsets_s(&script, start), [0, 2, 6]);
    assert!(!p.pending_path("k").exists());
    assert!(p.status().is_empty());
}

#[tokio::test(start_paused = true)]
async fn nothing_is_tried_before_it_is_due() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script::new([]);
    let p = pusher(&dir, policy(), script.clone()).await;
    p.push(diff("k")).await;
    assert_eq!(p.next_attempt_at(), Some(MonoTime::from_ms(2_000)));
    tokio::time::sleep(Duration::from_millis(1_999)).await;
    assert!(p.retry_due().await.is_empty());
    tokio::time::sleep(Duration::from_millis(1)).await;
    assert_eq!(p.retry_due().await.len(), 1);
}

#[tokio::test(start_paused = true)]
async fn a_refusal_is_not_retried() {
    let dir = tempfile::tempdir().unwrap();
    let script = Script::new([Err(PushError::Refused {
        url: "http://ground/".into(),
        status: 422,
        body: "objects[0].confidence: 1.5 is outside 0..=1".into(),
    })]);
    let p = pusher(&dir, policy(), script.clone()).await;
    let (_, event) = p.push(diff("k")).await;
    assert!(
        matches!(event, Some(PushEvent::Rejected { .. })),
        "{event:?}"
    );
    assert!(p.run_until_settled().await.is_empty());
    assert_eq!(script.asked_at.lock().unwrap().len(), 1);
    assert!(dir.path().join("rejected/k.json").exists());
}

#[tokio::test(start_paused = true)]
async fn rearm_gives_a_given_up_diff_a_fresh_budget() {
    let dir = tempfile::tempdir().unwrap();
    let one = RetryPolicy {
        max_attempts: 1,
        ..policy()
    };
    let script = Script::new([Err(down()), Ok(())]);
    let p = pusher(&dir, one, script.clone()).await;
    let (_, event) = p.push(diff("k")).await;
    assert!(matches!(event, Some(PushEvent::GaveUp { attempts: 1, .. })));
    assert_eq!(p.rearm(), 1);
    let events = p.retry_due().await;
    assert!(
        matches!(events.as_slice(), [PushEvent::Delivered { .. }]),
        "{events:?}"
    );
}

#[tokio::test(start_paused = true)]
async fn jitter_spreads_diffs_retried_together_and_stays_reproducible() {
    let jittery = RetryPolicy {
        jitter_pct: 50,
        ..policy()
    };
    let mut runs = Vec::new();
    for _ in 0..2 {
        let dir = tempfile::tempdir().unwrap();
        let p = pusher(&dir, jittery.clone(), Script::new([])).await;
        let mut at = Vec::new();
        for key in ["a", "b", "c"] {
            if let (_, Some(PushEvent::RetryScheduled { at: t, .. })) = p.push(diff(key)).await {
                at.push(t);
            }
        }
        runs.push(at);
    }
    assert_eq!(runs[0], runs[1], "same keys, same waits");
    let distinct: std::collections::BTreeSet<_> = runs[0].iter().collect();
    assert_eq!(distinct.len(), 3, "{:?}", runs[0]);
}
