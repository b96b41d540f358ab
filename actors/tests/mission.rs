//! The mission client actor against the real reference ground server on
//! loopback: confirmed targets go into the flight's diff, the push answers
//! the post-flight step at once, and a diff the server missed is retried
//! on the actor's own timer and delivered exactly once.

use std::sync::Arc;
use std::time::Duration;

use mxd_actors::clock::ShellClock;
use mxd_actors::mission::{MissionArgs, MissionClientActor, MissionMsg, MissionNotice};
use mxd_core::bit::MapObjectsPull;
use mxd_core::executor::SyncOutcome;
use mxd_core::mission::{MissionId, MissionLimits, parse_json};
use mxd_core::position::LatLon;
use mxd_core::retry::RetryPolicy;
use mxd_core::scan::{Candidate, CandidateId, CandidateStatus};
use mxd_core::time::MonoTime;
use mxd_ground::{Fault, GroundConfig, GroundServer};
use mxd_mission_client::{MissionClient, MissionClientConfig, PushEvent};
use ractor::{Actor, ActorRef, call};
use tokio::sync::mpsc;
use tokio::time::timeout;

fn candidate(id: u64) -> Candidate {
    Candidate {
        id: CandidateId(id),
        flight: 0,
        class: "vehicle".into(),
        confidence: 0.9,
        position: LatLon::new(-35.3620, 149.1650),
        first_seen: MonoTime::ZERO,
        last_seen: MonoTime::ZERO,
        distance_to_track_m: 3.0,
        status: CandidateStatus::Confirmed,
        tracks: vec![11],
    }
}

async fn start(
    state: &std::path::Path,
    server: Option<String>,
) -> (ActorRef<MissionMsg>, mpsc::UnboundedReceiver<MissionNotice>) {
    let mut cfg = MissionClientConfig::new(state, server);
    cfg.connect_timeout = Duration::from_millis(300);
    cfg.request_timeout = Duration::from_millis(500);
    cfg.push_retry = RetryPolicy {
        base: Duration::from_millis(100),
        factor: 2.0,
        cap: Duration::from_millis(400),
        max_attempts: 8,
        jitter_pct: 0,
    };
    let client = Arc::new(MissionClient::open(cfg).await.unwrap());
    let (tx, rx) = mpsc::unbounded_channel();
    let (actor, _) = Actor::spawn(
        None,
        MissionClientActor,
        MissionArgs {
            client,
            notices: tx,
            clock: ShellClock::start(),
            retry_check: Duration::from_millis(50),
        },
    )
    .await
    .unwrap();
    (actor, rx)
}

async fn delivered(notices: &mut mpsc::UnboundedReceiver<MissionNotice>) -> String {
    loop {
        let n = timeout(Duration::from_secs(10), notices.recv())
            .await
            .expect("no delivery within 10 s")
            .expect("notices closed");
        if let MissionNotice::Push(PushEvent::Delivered { key, .. }) = n {
            return key;
        }
    }
}

#[tokio::test]
async fn confirmed_targets_are_pushed_after_the_flight_and_a_missed_push_is_delivered_once() {
    let dir = tempfile::tempdir().unwrap();
    let ground = GroundServer::start(GroundConfig::loopback(dir.path().join("g.sqlite")))
        .await
        .unwrap();
    let (actor, mut notices) = start(&dir.path().join("state"), Some(ground.base_url())).await;

    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config/missions/copter-survey.json"),
    )
    .unwrap();
    let mission = parse_json(&text, &MissionLimits::default()).unwrap();
    let pull = call!(actor, |reply| MissionMsg::Pull {
        mission: Box::new(mission.clone()),
        reply
    })
    .unwrap();
    assert_eq!(pull.pull, MapObjectsPull::Fresh);

    // The server is down when the flight ends: the post-flight step is
    // answered at once (persisted), and the timer delivers it later.
    actor
        .send_message(MissionMsg::BeginFlight(MissionId("copter-survey".into())))
        .unwrap();
    actor
        .send_message(MissionMsg::Confirmed(Box::new(candidate(1))))
        .unwrap();
    ground.set_fault(Fault::Down).await.unwrap();
    let outcome = call!(actor, MissionMsg::Push).unwrap();
    assert!(
        matches!(&outcome, SyncOutcome::Persisted { reason } if reason.contains("pending")),
        "{outcome:?}"
    );
    let pending = call!(actor, MissionMsg::Pending).unwrap();
    assert_eq!(pending.len(), 1);
    let key = pending[0].key.clone();

    ground.set_fault(Fault::None).await.unwrap();
    assert_eq!(delivered(&mut notices).await, key);
    assert!(call!(actor, MissionMsg::Pending).unwrap().is_empty());
    let record = ground.key_record(&key).unwrap().expect("the server saw it");
    assert_eq!(record.applications, 1, "applied exactly once");
    let receipt = record.receipt.expect("acknowledged");
    assert_eq!(receipt.created, 1, "the confirmed target is in the diff");

    // A push without a flight begun says so and sends nothing.
    let outcome = call!(actor, MissionMsg::Push).unwrap();
    assert!(matches!(outcome, SyncOutcome::Persisted { reason } if reason.contains("no flight")));
    actor.stop(None);
}
