//! The scan controller actor on a real UDP socket: feed lines in, the
//! operator's decisions in, hints and target-follow out to the executor as
//! core events, proposals and refusals out to the operator.

use std::time::Duration;

use mxd_actors::clock::{ShellClock, unix_now_ms};
use mxd_actors::scan::{ScanActor, ScanArgs, ScanMsg, ScanNotice};
use mxd_core::executor::{Event, FlightState, TargetFollowEvent};
use mxd_core::scan::feed::{FeedError, FeedLimits};
use mxd_core::scan::{Decision, ScanConfig};
use mxd_core::telemetry::{GlobalPosition, Telemetry};
use ractor::{Actor, ActorProcessingErr, ActorRef, call};
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio::time::timeout;

/// Stands in for the executor's mailbox: every core event it is sent.
struct Collector;

impl Actor for Collector {
    type Msg = Event;
    type State = mpsc::UnboundedSender<Event>;
    type Arguments = mpsc::UnboundedSender<Event>;

    async fn pre_start(
        &self,
        _: ActorRef<Event>,
        tx: mpsc::UnboundedSender<Event>,
    ) -> Result<Self::State, ActorProcessingErr> {
        Ok(tx)
    }

    async fn handle(
        &self,
        _: ActorRef<Event>,
        e: Event,
        tx: &mut Self::State,
    ) -> Result<(), ActorProcessingErr> {
        let _ = tx.send(e);
        Ok(())
    }
}

fn sink(collector: &ActorRef<Event>) -> mxd_actors::scan::EventSink {
    let collector = collector.clone();
    std::sync::Arc::new(move |e| collector.send_message(e).is_ok())
}

const WAIT: Duration = Duration::from_secs(5);

async fn next<T>(rx: &mut mpsc::UnboundedReceiver<T>) -> T {
    timeout(WAIT, rx.recv())
        .await
        .expect("nothing arrived within 5 s")
        .expect("channel closed")
}

fn telemetry(lat: f64, lon: f64) -> Event {
    Event::Telemetry(Box::new(Telemetry {
        position: Some(GlobalPosition {
            lat_deg: lat,
            lon_deg: lon,
            alt_amsl_m: 620.0,
            alt_rel_m: 35.0,
            vel_north_m_s: 0.0,
            vel_east_m_s: 0.0,
            vel_down_m_s: 0.0,
            heading_deg: None,
        }),
        ..Telemetry::default()
    }))
}

fn line(track: u64, lat: f64, lon: f64) -> String {
    format!(
        r#"{{"v":1,"track_id":{track},"class":"vehicle","confidence":0.9,"position":{{"kind":"at","lat_deg":{lat},"lon_deg":{lon}}},"seen_unix_ms":{}}}"#,
        unix_now_ms()
    )
}

/// A scan controller whose executor is a collector: its actor, the events
/// the executor would get, and the operator's notices.
struct Running {
    scan: ActorRef<ScanMsg>,
    collector: ActorRef<Event>,
    events: mpsc::UnboundedReceiver<Event>,
    notices: mpsc::UnboundedReceiver<ScanNotice>,
}

async fn start(config: ScanConfig, feed: Option<std::net::SocketAddr>) -> Running {
    let (events_tx, events) = mpsc::unbounded_channel();
    let (collector, _) = Actor::spawn(None, Collector, events_tx).await.unwrap();
    let (notices_tx, notices) = mpsc::unbounded_channel();
    let (scan, _) = Actor::spawn(
        None,
        ScanActor,
        ScanArgs {
            config,
            feed,
            limits: FeedLimits::default(),
            executor: sink(&collector),
            notices: notices_tx,
            clock: ShellClock::start(),
            tick: Duration::from_millis(100),
        },
    )
    .await
    .unwrap();
    Running {
        scan,
        collector,
        events,
        notices,
    }
}

#[tokio::test]
async fn feed_lines_become_proposals_and_decisions_reach_the_executor() {
    // Every sighting moves the follow target (the rate limit is the core's,
    // tested there).
    let config = ScanConfig {
        follow_update_interval: Duration::ZERO,
        ..ScanConfig::default()
    };
    let Running {
        scan,
        collector,
        mut events,
        mut notices,
    } = start(config, Some("127.0.0.1:0".parse().unwrap())).await;
    let addr = call!(scan, ScanMsg::FeedAddr).unwrap().expect("bound");
    scan.send_message(ScanMsg::FlightState(FlightState::FlyMission))
        .unwrap();
    scan.send_message(telemetry(-35.3632, 149.1652).into())
        .unwrap();

    let detector = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let datagram = format!("{}\n{{\"v\":1}}\n", line(11, -35.3620, 149.1650));
    detector.send_to(datagram.as_bytes(), addr).await.unwrap();

    let ScanNotice::Proposed(candidate) = next(&mut notices).await else {
        panic!("the good line first")
    };
    assert_eq!(candidate.class, "vehicle");
    assert!(matches!(
        next(&mut notices).await,
        ScanNotice::FeedRejected(FeedError::Malformed(_))
    ));
    let stats = call!(scan, ScanMsg::FeedStats).unwrap();
    assert_eq!((stats.accepted, stats.rejected), (1, 1));

    scan.send_message(ScanMsg::Decision(Decision::Confirm(candidate.id)))
        .unwrap();
    match next(&mut events).await {
        Event::MiddleWaypointHint { target, .. } => {
            assert!((target.lat_deg + 35.3620).abs() < 1e-9);
            assert_eq!(target.alt_m, 35.0, "at the vehicle's altitude");
        }
        other => panic!("a hint, got {other:?}"),
    }
    assert!(matches!(next(&mut notices).await, ScanNotice::Confirmed(_)));

    scan.send_message(ScanMsg::Decision(Decision::Follow(candidate.id)))
        .unwrap();
    assert!(matches!(
        next(&mut events).await,
        Event::TargetFollow(TargetFollowEvent::Started)
    ));
    assert!(matches!(
        next(&mut events).await,
        Event::FollowTarget { .. }
    ));
    // The target moves: the follow target moves with it.
    detector
        .send_to(line(11, -35.3615, 149.1650).as_bytes(), addr)
        .await
        .unwrap();
    match next(&mut events).await {
        Event::FollowTarget { target } => assert!((target.lat_deg + 35.3615).abs() < 1e-9),
        other => panic!("a follow target, got {other:?}"),
    }
    scan.send_message(ScanMsg::Decision(Decision::Release))
        .unwrap();
    assert!(matches!(
        next(&mut events).await,
        Event::TargetFollow(TargetFollowEvent::Released)
    ));
    scan.stop(None);
    collector.stop(None);
}

#[tokio::test]
async fn follow_before_fly_mission_is_refused_to_the_operator_and_the_executor_hears_nothing() {
    let Running {
        scan,
        collector,
        mut events,
        mut notices,
    } = start(ScanConfig::default(), None).await;
    scan.send_message(ScanMsg::FlightState(FlightState::TakeOff))
        .unwrap();
    scan.send_message(ScanMsg::Feed {
        bytes: line(3, -35.3620, 149.1650).into_bytes(),
        received_unix_ms: unix_now_ms(),
    })
    .unwrap();
    let ScanNotice::Proposed(c) = next(&mut notices).await else {
        panic!("proposed")
    };
    let answer = call!(scan, |reply| ScanMsg::Decide {
        flight: Some(c.flight),
        decision: Decision::Follow(c.id),
        reply
    })
    .unwrap();
    assert!(
        answer.is_err_and(|r| r.contains("FLY_MISSION")),
        "the reason goes back"
    );
    assert!(matches!(
        next(&mut notices).await,
        ScanNotice::DecisionRefused { .. }
    ));
    assert!(
        timeout(Duration::from_millis(300), events.recv())
            .await
            .is_err(),
        "the executor is told nothing"
    );
    scan.stop(None);
    collector.stop(None);
}
