//! The scan controller and the mission client in the daemon's tree, with
//! the simulated vehicle, the reference ground server on loopback, a
//! detector played by the test on the real detection feed, and a scripted
//! ground station on the real operator link.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mxd::station::{Station, accepted};
use mxd_actors::clock::unix_now_ms;
use mxd_actors::scan::ScanMsg;
use mxd_core::config::ScanSection;
use mxd_core::executor::{Command, FlightState};
use mxd_core::intent::Intent;
use mxd_ground::{Fault, GroundConfig, GroundHandle, GroundServer};
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl::detector::Sighting;
use tokio::net::UdpSocket;

use crate::tree::{FLIGHT, Rig, Setup};

/// Between the survey's first two waypoints, a little south of the leg.
const TARGET: (f64, f64) = (-35.36290, 149.16680);

async fn ground(dir: &std::path::Path) -> GroundHandle {
    GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts")
}

/// A daemon with a scan controller (feed on a free port) and a mission
/// client talking to `server`.
async fn rig(test: &str, server: String) -> Rig {
    Rig::start(
        test,
        Setup {
            tweak: Box::new(move |loaded| {
                loaded.config.executor.bit.require_scan_controller = true;
                let mut scan = ScanSection {
                    feed: "127.0.0.1:0".into(),
                    ..ScanSection::default()
                };
                // The vehicle runs 20x faster than the wall clock: follow
                // updates as fast as the test sends sightings.
                scan.rules.follow_update_interval = Duration::from_millis(100);
                loaded.config.scan = Some(scan);
                let mut mc = toml::Table::new();
                mc.insert("server".into(), toml::Value::String(server));
                mc.insert("connect_timeout".into(), "300ms".into());
                mc.insert("request_timeout".into(), "1s".into());
                let mut retry = toml::Table::new();
                retry.insert("base".into(), "200ms".into());
                retry.insert("cap".into(), "1s".into());
                retry.insert("max_attempts".into(), 30.into());
                mc.insert("push_retry".into(), toml::Value::Table(retry));
                loaded.config.mission_client = Some(mc);
            }),
            ..Setup::default()
        },
    )
    .await
}

async fn feed_addr(rig: &Rig) -> SocketAddr {
    let scan = rig
        .daemon()
        .tree
        .peers
        .scan()
        .expect("scan controller running");
    ractor::call_t!(scan, ScanMsg::FeedAddr, 2_000)
        .unwrap()
        .expect("feed bound")
}

async fn sight(feed: SocketAddr, track: u64, at: (f64, f64)) {
    let line = Sighting {
        track_id: track,
        class: "vehicle".into(),
        confidence: 0.9,
        lat_deg: at.0,
        lon_deg: at.1,
    }
    .feed_line(unix_now_ms());
    let s = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    s.send_to(line.as_bytes(), feed).await.unwrap();
}

/// The candidate id the ground station was shown for a target.
async fn candidate(station: &Station) -> String {
    let r = station
        .wait_for("target candidate", Duration::from_secs(10), |e| {
            matches!(e, OutboundEvent::TargetCandidate(_))
        })
        .await
        .unwrap();
    let OutboundEvent::TargetCandidate(c) = r.event else {
        unreachable!()
    };
    assert_eq!(c.class, "vehicle");
    assert_eq!(c.status, "candidate");
    c.candidate_id
}

async fn launch(rig: &Rig) -> Station {
    let station = rig.station().await;
    station
        .wait_state("BIT_OK", Duration::from_secs(60))
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    let r = station
        .command(Action::Launch, "targets e2e")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await
        .unwrap();
    station
}

/// The plan index the latest patch set current to, once it was sent.
fn patch_set_current(rig: &Rig) -> Option<u16> {
    rig.intents().into_iter().rev().find_map(|i| match i {
        Intent::SetCurrent { plan_index } => Some(plan_index),
        _ => None,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_confirmed_target_is_flown_to_and_pushed_after_the_flight_exactly_once() {
    let dir = std::env::temp_dir().join(format!("mxd-tests/targets-ground-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let server = ground(&dir).await;
    let rig = rig("targets-confirm", server.base_url()).await;
    let feed = feed_addr(&rig).await;

    // Follow before FLY_MISSION is refused with the reason, and audited.
    let station = rig.station().await;
    sight(feed, 7, TARGET).await;
    let id = candidate(&station).await;
    let r = station
        .command(
            Action::Follow {
                candidate_id: id.clone(),
            },
            "too early",
        )
        .await
        .unwrap();
    assert!(!accepted(&r), "{r:?}");
    assert!(r.reason.contains("FLY_MISSION"), "{r:?}");
    station.stop().await;

    let station = launch(&rig).await;
    let link = rig.daemon().tree.peers.link_handle().expect("link");
    let mut telemetry = link.telemetry();
    let confirmed_at = Instant::now();
    let r = station
        .command(
            Action::ConfirmTarget {
                candidate_id: id.clone(),
            },
            "inspect it",
        )
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    // Confirm → MISSION_CURRENT on the middle waypoint.
    let latency = loop {
        if let Some(index) = patch_set_current(&rig)
            && telemetry.borrow().mission_current == Some(index)
        {
            break confirmed_at.elapsed();
        }
        assert!(
            confirmed_at.elapsed() < Duration::from_secs(10),
            "MISSION_CURRENT never showed the middle waypoint; intents {:?}",
            rig.intents()
        );
        let _ = tokio::time::timeout(Duration::from_millis(20), telemetry.changed()).await;
    };
    eprintln!(
        "operator confirm -> MISSION_CURRENT on the middle waypoint: {} ms",
        latency.as_millis()
    );
    assert!(latency < Duration::from_secs(2), "{latency:?}");
    // The patch put the target first and kept the rest of the route.
    let patch = rig
        .notices()
        .into_iter()
        .rev()
        .find_map(|n| match n.command {
            Command::UploadMission { plan, .. } => Some(plan),
            _ => None,
        })
        .expect("a patch upload");
    assert!(patch.items.len() > 5, "the rest of the route: {patch:?}");

    // The ground server is down when the vehicle lands: DONE all the same,
    // the diff kept on disk, delivered once the server is back.
    server.set_fault(Fault::Down).await.unwrap();
    station
        .wait_state("DONE", FLIGHT)
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    let mc = rig
        .daemon()
        .tree
        .peers
        .mission_client()
        .expect("mission client");
    let pending = ractor::call_t!(mc, mxd_actors::mission::MissionMsg::Pending, 2_000).unwrap();
    assert_eq!(pending.len(), 1, "{pending:?}");
    let key = pending[0].key.clone();
    assert_eq!(pending[0].objects, 1, "the confirmed target is in the diff");
    server.set_fault(Fault::None).await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let left = ractor::call_t!(mc, mxd_actors::mission::MissionMsg::Pending, 2_000).unwrap();
        if left.is_empty() {
            break;
        }
        assert!(Instant::now() < deadline, "still pending: {left:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let record = server.key_record(&key).unwrap().expect("the server saw it");
    assert_eq!(record.applications, 1, "applied exactly once: {record:?}");
    assert_eq!(record.receipt.expect("acknowledged").created, 1);
    assert!(
        rig.states().contains(&FlightState::PostFlightSync),
        "{:?}",
        rig.states()
    );
    station.stop().await;
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn follow_moves_the_vehicle_with_the_target_and_release_resumes_the_route() {
    let dir = std::env::temp_dir().join(format!("mxd-tests/targets-follow-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let server = ground(&dir).await;
    let rig = rig("targets-follow", server.base_url()).await;
    let feed = feed_addr(&rig).await;
    let station = launch(&rig).await;

    sight(feed, 9, TARGET).await;
    let id = candidate(&station).await;
    let r = station
        .command(Action::Follow { candidate_id: id }, "follow it")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    // The target drives east; each sighting moves the follow target.
    for step in 1..=3 {
        tokio::time::sleep(Duration::from_millis(150)).await;
        sight(feed, 9, (TARGET.0, TARGET.1 + 0.0001 * f64::from(step))).await;
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    let repositions = loop {
        let n: Vec<f64> = rig
            .intents()
            .into_iter()
            .filter_map(|i| match i {
                Intent::Reposition { lon_deg, .. } => Some(lon_deg),
                _ => None,
            })
            .collect();
        if n.len() >= 3 || Instant::now() > deadline {
            break n;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert!(repositions.len() >= 3, "{repositions:?}");
    assert!(
        repositions.windows(2).all(|w| w[1] > w[0]),
        "the vehicle is sent where the target went: {repositions:?}"
    );
    let r = station.command(Action::Release, "done").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    station
        .wait_state("DONE", FLIGHT)
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    // The resume was a patch and then AUTO again, not an RTL.
    let intents = rig.intents();
    let released = intents
        .iter()
        .rposition(|i| matches!(i, Intent::Reposition { .. }))
        .unwrap();
    assert!(
        intents[released..]
            .iter()
            .any(|i| matches!(i, Intent::SetMode(mxd_core::telemetry::FlightMode::Auto))),
        "{intents:?}"
    );
    assert!(
        !intents.iter().any(|i| matches!(i, Intent::ReturnToLaunch)),
        "{intents:?}; alerts {:?}",
        rig.notices()
            .into_iter()
            .filter_map(|n| match n.command {
                Command::Alert(a) => Some(a.message),
                _ => None,
            })
            .collect::<Vec<_>>()
    );
    station.stop().await;
    rig.stop().await;
}
