//! F8 against the real reference server over loopback: real sockets, real
//! files, real time with short timeouts. No mocks.
//!
//! Index:
//! - pull: `pull_fresh_then_cached_then_unavailable`,
//!   `the_cache_answers_only_for_its_own_area`, `a_corrupt_cache_is_not_trusted`
//! - missions: `missions_load_from_the_server_in_both_formats_and_from_files`,
//!   `a_bad_mission_is_rejected_with_the_validators_errors_and_the_good_one_stays`
//! - push: `a_push_is_delivered_once`,
//!   `a_failed_push_is_persisted_retried_and_delivered_exactly_once` (down,
//!   500s, slow beyond the timeout, dropped before and after commit),
//!   `after_the_last_retry_it_gives_up_and_a_later_start_delivers`,
//!   `a_restart_between_attempts_delivers_once`,
//!   `a_refused_diff_is_kept_apart_and_not_retried`,
//!   `without_a_server_the_diff_stays_pending`,
//!   `one_process_per_state_folder`

use std::path::{Path, PathBuf};
use std::time::Duration;

use mxd_core::bit::MapObjectsPull;
use mxd_core::executor::SyncOutcome;
use mxd_core::mission::{Mission, MissionId, MissionLimits, parse_json};
use mxd_core::retry::RetryPolicy;
use mxd_ground::{Fault, GroundConfig, GroundHandle, GroundServer, StoredMission};
use mxd_mission_client::{
    MapObject, MissionClient, MissionClientConfig, MissionLoadError, MissionSource, ObjectStatus,
    OpenError, Position, PushEvent,
};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn survey() -> Mission {
    let text = std::fs::read_to_string(repo().join("config/missions/copter-survey.json")).unwrap();
    parse_json(&text, &MissionLimits::default()).unwrap()
}

async fn server(dir: &Path) -> GroundHandle {
    GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .unwrap()
}

fn quick_retry() -> RetryPolicy {
    RetryPolicy {
        base: Duration::from_millis(50),
        factor: 2.0,
        cap: Duration::from_millis(400),
        max_attempts: 4,
        jitter_pct: 0,
    }
}

fn config(state: &Path, server: Option<&GroundHandle>) -> MissionClientConfig {
    let mut c = MissionClientConfig::new(state, server.map(|s| s.base_url()));
    c.connect_timeout = Duration::from_millis(300);
    c.request_timeout = Duration::from_millis(500);
    c.push_retry = quick_retry();
    c
}

async fn client(state: &Path, server: Option<&GroundHandle>) -> MissionClient {
    MissionClient::open(config(state, server)).await.unwrap()
}

fn object(id: &str, lat: f64, lon: f64) -> MapObject {
    MapObject {
        id: id.into(),
        class: "vehicle".into(),
        position: Position { lat, lon },
        confidence: 0.75,
        first_seen_unix_ms: 1_766_000_000_000,
        last_seen_unix_ms: 1_766_000_060_000,
        status: ObjectStatus::Candidate,
        source_mission: "copter-survey".into(),
    }
}

/// A flight's diff with one object inside the survey's area.
fn flight_diff(c: &MissionClient, object_id: &str) -> mxd_mission_client::MapObjectsDiff {
    let mut flight = c.begin_flight(&MissionId("copter-survey".into()));
    flight
        .record(object(object_id, -35.3625, 149.1665))
        .unwrap();
    flight.diff()
}

fn pending_files(c: &MissionClient) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(c.layout().pending_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Waits (real time) for the next scheduled retry and runs it.
async fn next_retry(c: &MissionClient) -> Vec<PushEvent> {
    let at = c.next_retry_at().expect("a retry is scheduled");
    tokio::time::sleep_until(c.pusher().clock().instant(at)).await;
    c.retry_due().await
}

#[tokio::test]
async fn pull_fresh_then_cached_then_unavailable() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    let c = client(&dir.path().join("state"), Some(&s)).await;
    let seeded = c.push_flight(flight_diff(&c, "car-1")).await;
    assert_eq!(seeded.outcome, SyncOutcome::Delivered);
    let m = survey();

    let fresh = c.pull_map_objects(&m).await;
    assert_eq!(fresh.pull, MapObjectsPull::Fresh);
    assert_eq!(fresh.objects.len(), 1);
    assert_eq!(fresh.cache_error, None);
    let cache = c.cached_map_objects().unwrap().unwrap();
    assert_eq!(cache.objects, fresh.objects);
    assert_eq!(cache.bbox, c.area_of(&m));

    s.set_fault(Fault::Down).await.unwrap();
    let cached = c.pull_map_objects(&m).await;
    match cached.pull {
        MapObjectsPull::Cached { age } => assert!(age < Duration::from_secs(60), "{age:?}"),
        other => panic!("expected Cached, got {other:?}"),
    }
    assert_eq!(cached.objects, fresh.objects);

    let elsewhere = client(&dir.path().join("other-state"), Some(&s)).await;
    match elsewhere.pull_map_objects(&m).await.pull {
        MapObjectsPull::Unavailable { reason } => {
            assert!(reason.contains("no cache"), "{reason}");
            assert!(reason.contains("pulling http://"), "{reason}");
        }
        other => panic!("expected Unavailable, got {other:?}"),
    }
}

#[tokio::test]
async fn the_cache_answers_only_for_its_own_area() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    let c = client(&dir.path().join("state"), Some(&s)).await;
    let m = survey();
    assert_eq!(c.pull_map_objects(&m).await.pull, MapObjectsPull::Fresh);
    s.set_fault(Fault::Status500).await.unwrap();
    let far = mxd_mission_client::Bbox {
        min_lat: 10.0,
        min_lon: 10.0,
        max_lat: 10.1,
        max_lon: 10.1,
    };
    match c.pull_area(far).await.pull {
        MapObjectsPull::Unavailable { reason } => {
            assert!(reason.contains("500"), "{reason}");
            assert!(reason.contains("covers another area"), "{reason}");
        }
        other => panic!("expected Unavailable, got {other:?}"),
    }
}

#[tokio::test]
async fn a_corrupt_cache_is_not_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    let c = client(&dir.path().join("state"), Some(&s)).await;
    let m = survey();
    assert_eq!(c.pull_map_objects(&m).await.pull, MapObjectsPull::Fresh);
    // Our writes are atomic; this is damage from outside.
    std::fs::write(c.layout().cache(), b"{\"format\": \"mxd-map-obj").unwrap();
    s.set_fault(Fault::Down).await.unwrap();
    match c.pull_map_objects(&m).await.pull {
        MapObjectsPull::Unavailable { reason } => assert!(reason.contains("unusable"), "{reason}"),
        other => panic!("expected Unavailable, got {other:?}"),
    }
}

#[tokio::test]
async fn missions_load_from_the_server_in_both_formats_and_from_files() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    s.put_mission(&StoredMission::Checked(Box::new(survey())), "copter-survey")
        .unwrap();
    let c = client(&dir.path().join("state"), Some(&s)).await;

    let json = MissionSource::parse(&format!("{}/missions/copter-survey", s.base_url())).unwrap();
    let loaded = c.load_mission(&json).await.unwrap();
    assert_eq!(loaded.mission, survey());
    assert_eq!(loaded.last_good_error, None);
    assert_eq!(c.last_good_mission().unwrap(), Some(survey()));

    let plan = MissionSource::parse(&format!(
        "{}/missions/copter-survey?format=plan",
        s.base_url()
    ))
    .unwrap();
    let from_plan = c.load_mission(&plan).await.unwrap().mission;
    assert_eq!(from_plan.id.0, "copter-survey");
    assert_eq!(from_plan.fences, survey().fences);

    let file = MissionSource::parse(
        repo()
            .join("config/missions/plane-survey.json")
            .to_str()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(
        c.load_mission(&file).await.unwrap().mission.id.0,
        "plane-survey"
    );
    assert_eq!(c.last_good_mission().unwrap().unwrap().id.0, "plane-survey");
}

#[tokio::test]
async fn a_bad_mission_is_rejected_with_the_validators_errors_and_the_good_one_stays() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    s.put_mission(&StoredMission::Checked(Box::new(survey())), "copter-survey")
        .unwrap();
    let c = client(&dir.path().join("state"), Some(&s)).await;
    let source = MissionSource::parse(&format!("{}/missions/copter-survey", s.base_url())).unwrap();
    c.load_mission(&source).await.unwrap();
    let good_bytes = std::fs::read(c.layout().last_good_mission()).unwrap();

    // The server now serves a broken version of the same mission.
    let mut doc: serde_json::Value =
        serde_json::from_str(&mxd_core::mission::to_json(&survey())).unwrap();
    doc["waypoints"][0]["lat"] = serde_json::json!(123.0);
    doc["geofences"][0]["kind"] = serde_json::json!("keep_out");
    s.put_mission(
        &StoredMission::Unchecked {
            body: doc.to_string(),
            format: mxd_ground::db::MissionFormat::Json,
        },
        "copter-survey",
    )
    .unwrap();
    match c.load_mission(&source).await {
        Err(MissionLoadError::Invalid { errors, .. }) => {
            assert_eq!(errors.at("waypoints[0].lat").count(), 1, "{errors}");
            assert_eq!(errors.at("geofences[0].kind").count(), 1, "{errors}");
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
    assert_eq!(
        std::fs::read(c.layout().last_good_mission()).unwrap(),
        good_bytes
    );
    assert_eq!(c.last_good_mission().unwrap(), Some(survey()));

    // Valid for the server, too high for this drone's limits.
    s.put_mission(&StoredMission::Checked(Box::new(survey())), "copter-survey")
        .unwrap();
    let mut strict = config(&dir.path().join("strict-state"), Some(&s));
    strict.mission_limits.max_alt_m = 25.0;
    let strict = MissionClient::open(strict).await.unwrap();
    match strict.load_mission(&source).await {
        Err(MissionLoadError::Invalid { errors, .. }) => {
            assert!(errors.to_string().contains("alt_m"), "{errors}");
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
    assert_eq!(strict.last_good_mission().unwrap(), None);

    // A server that is not there is a fetch error, and changes nothing.
    s.set_fault(Fault::Down).await.unwrap();
    assert!(matches!(
        c.load_mission(&source).await,
        Err(MissionLoadError::Fetch { .. })
    ));
    assert_eq!(
        std::fs::read(c.layout().last_good_mission()).unwrap(),
        good_bytes
    );
}

#[tokio::test]
async fn a_push_is_delivered_once() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    let c = client(&dir.path().join("state"), Some(&s)).await;
    let diff = flight_diff(&c, "car-1");
    let key = diff.idempotency_key.clone();
    let report = c.push_flight(diff).await;
    assert_eq!(report.outcome, SyncOutcome::Delivered);
    assert!(matches!(
        report.event,
        Some(PushEvent::Delivered {
            replayed: false,
            attempts: 1,
            ..
        })
    ));
    assert!(pending_files(&c).is_empty());
    let record = s.key_record(&key).unwrap().unwrap();
    assert_eq!((record.requests, record.applications), (1, 1));
    assert_eq!(record.receipt.unwrap().created, 1);
}

#[tokio::test]
async fn a_failed_push_is_persisted_retried_and_delivered_exactly_once() {
    let faults = [
        Fault::Down,
        Fault::Status500,
        Fault::Slow {
            delay: Duration::from_secs(2),
        },
        Fault::DropBeforeCommit,
        Fault::DropAfterCommit,
    ];
    for fault in faults {
        let dir = tempfile::tempdir().unwrap();
        let s = server(dir.path()).await;
        let c = client(&dir.path().join("state"), Some(&s)).await;
        s.set_fault(fault.clone()).await.unwrap();
        let diff = flight_diff(&c, "car-1");
        let key = diff.idempotency_key.clone();
        let body = serde_json::to_vec(&diff).unwrap();

        let report = c.push_flight(diff).await;
        let SyncOutcome::Persisted { reason } = &report.outcome else {
            panic!("{fault:?}: expected Persisted, got {:?}", report.outcome);
        };
        assert!(reason.contains("diff pending at"), "{fault:?}: {reason}");
        assert_eq!(pending_files(&c), [format!("{key}.json")], "{fault:?}");
        assert_eq!(
            std::fs::read(c.pusher().pending_path(&key)).unwrap(),
            body,
            "{fault:?}: the pending file is the body sent"
        );

        // Still failing: the second attempt schedules a longer wait.
        let first_at = c.next_retry_at().unwrap();
        let events = next_retry(&c).await;
        let [
            PushEvent::RetryScheduled {
                attempts: 2, at, ..
            },
        ] = events.as_slice()
        else {
            panic!("{fault:?}: {events:?}");
        };
        assert!(
            at.saturating_since(first_at) >= Duration::from_millis(100),
            "{fault:?}: {first_at:?} then {at:?}"
        );

        s.set_fault(Fault::None).await.unwrap();
        let events = next_retry(&c).await;
        let [
            PushEvent::Delivered {
                attempts: 3,
                replayed,
                ..
            },
        ] = events.as_slice()
        else {
            panic!("{fault:?}: {events:?}");
        };
        let applied_early = matches!(fault, Fault::Slow { .. } | Fault::DropAfterCommit);
        assert_eq!(*replayed, applied_early, "{fault:?}");
        assert!(pending_files(&c).is_empty(), "{fault:?}");
        assert_eq!(c.next_retry_at(), None);
        let record = s.key_record(&key).unwrap().unwrap();
        assert_eq!(record.applications, 1, "{fault:?}: {record:?}");
        let reached_the_handler: u32 = match fault {
            Fault::Down | Fault::Status500 | Fault::DropBeforeCommit => 1,
            _ => 3,
        };
        assert_eq!(
            record.requests, reached_the_handler,
            "{fault:?}: {record:?}"
        );
        s.stop().await;
    }
}

#[tokio::test]
async fn after_the_last_retry_it_gives_up_and_a_later_start_delivers() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let s = server(dir.path()).await;
    s.set_fault(Fault::Down).await.unwrap();
    let key = {
        let c = client(&state, Some(&s)).await;
        let diff = flight_diff(&c, "car-1");
        let key = diff.idempotency_key.clone();
        assert!(matches!(
            c.push_flight(diff).await.outcome,
            SyncOutcome::Persisted { .. }
        ));
        let events = c.pusher().run_until_settled().await;
        let last = events.last().unwrap();
        let PushEvent::GaveUp {
            attempts, reason, ..
        } = last
        else {
            panic!("{events:?}");
        };
        assert_eq!(*attempts, quick_retry().max_attempts);
        assert!(reason.contains("cannot reach"), "{reason}");
        assert_eq!(
            last.sync_outcome(c.pusher().clock().now(), &c.pusher().pending_path(&key)),
            SyncOutcome::Persisted {
                reason: format!(
                    "{reason}; gave up after 4 attempts, diff kept at {} for a later start",
                    c.pusher().pending_path(&key).display()
                )
            }
        );
        assert_eq!(c.next_retry_at(), None);
        assert!(c.pending()[0].gave_up);
        key
    };
    s.set_fault(Fault::None).await.unwrap();
    let c = client(&state, Some(&s)).await;
    assert_eq!(c.recovered().pending, std::slice::from_ref(&key));
    let events = c.retry_due().await;
    assert!(
        matches!(
            events.as_slice(),
            [PushEvent::Delivered {
                replayed: false,
                ..
            }]
        ),
        "{events:?}"
    );
    assert_eq!(s.key_record(&key).unwrap().unwrap().applications, 1);
    assert!(pending_files(&c).is_empty());
}

#[tokio::test]
async fn a_restart_between_attempts_delivers_once() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let s = server(dir.path()).await;
    s.set_fault(Fault::DropAfterCommit).await.unwrap();
    let key = {
        let c = client(&state, Some(&s)).await;
        let diff = flight_diff(&c, "car-1");
        let key = diff.idempotency_key.clone();
        assert!(matches!(
            c.push_flight(diff).await.outcome,
            SyncOutcome::Persisted { .. }
        ));
        key
    };
    // The server applied it; the client never heard.
    assert_eq!(s.key_record(&key).unwrap().unwrap().applications, 1);
    s.set_fault(Fault::None).await.unwrap();
    let c = client(&state, Some(&s)).await;
    let events = c.retry_due().await;
    assert!(
        matches!(
            events.as_slice(),
            [PushEvent::Delivered { replayed: true, .. }]
        ),
        "{events:?}"
    );
    let record = s.key_record(&key).unwrap().unwrap();
    assert_eq!((record.requests, record.applications), (2, 1));
}

#[tokio::test]
async fn a_refused_diff_is_kept_apart_and_not_retried() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    let c = client(&dir.path().join("state"), Some(&s)).await;
    let first = flight_diff(&c, "car-1");
    let key = first.idempotency_key.clone();
    assert_eq!(
        c.push_flight(first.clone()).await.outcome,
        SyncOutcome::Delivered
    );
    // The same key again with other content: the server says 409.
    let mut reused = first;
    reused.objects[0].confidence = 0.1;
    let report = c.push_flight(reused).await;
    let Some(PushEvent::Rejected { reason, path, .. }) = &report.event else {
        panic!("{report:?}");
    };
    assert!(reason.contains("409"), "{reason}");
    assert_eq!(path, &c.layout().rejected_dir().join(format!("{key}.json")));
    assert!(path.exists());
    assert!(
        std::fs::read_to_string(c.layout().rejected_dir().join(format!("{key}.reason.txt")))
            .unwrap()
            .contains("409")
    );
    assert!(pending_files(&c).is_empty());
    assert_eq!(c.next_retry_at(), None);
    assert_eq!(s.key_record(&key).unwrap().unwrap().applications, 1);
}

#[tokio::test]
async fn without_a_server_the_diff_stays_pending() {
    let dir = tempfile::tempdir().unwrap();
    let c = client(&dir.path().join("state"), None).await;
    let diff = flight_diff(&c, "car-1");
    let key = diff.idempotency_key.clone();
    let report = c.push_flight(diff).await;
    let SyncOutcome::Persisted { reason } = report.outcome else {
        panic!();
    };
    assert!(
        reason.contains("no MapObjects server configured"),
        "{reason}"
    );
    assert_eq!(pending_files(&c), [format!("{key}.json")]);
    assert_eq!(c.next_retry_at(), None);
    assert!(matches!(
        c.pull_map_objects(&survey()).await.pull,
        MapObjectsPull::Unavailable { .. }
    ));
}

#[tokio::test]
async fn one_process_per_state_folder() {
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state");
    let _first = client(&state, None).await;
    match MissionClient::open(config(&state, None)).await {
        Err(OpenError::Locked { path }) => assert_eq!(path, state),
        other => panic!("expected Locked, got {other:?}"),
    }
}

/// Damage done to a file's bytes.
type Damage = fn(&[u8]) -> Vec<u8>;

/// Flips one bit of the first `:` in the file, as SD-card rot does.
fn flip_colon(bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    let at = b.iter().position(|&c| c == b':').unwrap();
    b[at] ^= 0x01;
    b
}

#[tokio::test]
async fn damaged_state_files_are_moved_aside_at_open_and_the_client_starts() {
    let dir = tempfile::tempdir().unwrap();
    let s = server(dir.path()).await;
    s.put_mission(&StoredMission::Checked(Box::new(survey())), "copter-survey")
        .unwrap();
    let state = dir.path().join("state");
    let (cache, last_good, pending) = {
        let c = client(&state, None).await;
        c.push_flight(flight_diff(&c, "car-1")).await;
        drop(c);
        let c = client(&state, Some(&s)).await;
        assert_eq!(
            c.pull_map_objects(&survey()).await.pull,
            MapObjectsPull::Fresh
        );
        let source =
            MissionSource::parse(&format!("{}/missions/copter-survey", s.base_url())).unwrap();
        c.load_mission(&source).await.unwrap();
        let l = c.layout().clone();
        // The pending diff was delivered on this start; put one back.
        let diff = flight_diff(&c, "car-2");
        let key = diff.idempotency_key.clone();
        let body = serde_json::to_vec(&diff).unwrap();
        drop(c);
        let pending = l.pending_dir().join(format!("{key}.json"));
        std::fs::write(&pending, &body).unwrap();
        (l.cache(), l.last_good_mission(), pending)
    };
    let good: Vec<Vec<u8>> = [&cache, &last_good, &pending]
        .iter()
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    let damages: [(&str, Damage); 4] = [
        ("flipped byte", flip_colon),
        ("torn", |b| b[..b.len() / 2].to_vec()),
        ("garbage", |_| b"\x00\xff\x13 not json".to_vec()),
        ("empty", |_| Vec::new()),
    ];
    for (what, damage) in damages {
        for (path, bytes) in [&cache, &last_good, &pending].iter().zip(&good) {
            std::fs::write(path, damage(bytes)).unwrap();
        }
        let c = client(&state, None).await;
        let q = &c.recovered().quarantined;
        assert_eq!(q.len(), 3, "{what}: {q:?}");
        for (kept, reason) in q {
            assert!(!reason.is_empty(), "{what}");
            assert!(kept.exists(), "{what}: {}", kept.display());
        }
        let names: Vec<String> = q
            .iter()
            .map(|(p, _)| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        for prefix in ["cache.corrupt-", "last-good.corrupt-"] {
            assert!(
                names.iter().any(|n| n.starts_with(prefix)),
                "{what}: {names:?}"
            );
        }
        assert!(
            q.iter()
                .any(|(p, _)| p.starts_with(c.layout().rejected_dir())),
            "{what}: {names:?}"
        );
        assert!(
            !cache.exists() && !last_good.exists() && !pending.exists(),
            "{what}"
        );
        assert_eq!(c.last_good_mission().unwrap(), None, "{what}");
        match c.pull_map_objects(&survey()).await.pull {
            MapObjectsPull::Unavailable { reason } => {
                assert!(reason.contains("no cache"), "{what}: {reason}")
            }
            other => panic!("{what}: {other:?}"),
        }
        drop(c);
        // Nothing more to recover on the next start.
        let c = client(&state, None).await;
        assert!(c.recovered().quarantined.is_empty(), "{what}");
    }
}
