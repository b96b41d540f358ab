//! The scan controller and the mission client in the daemon's tree, with
//! the simulated vehicle, the reference ground server on loopback, a
//! detector played by the test on the real detection feed, and a scripted
//! ground station on the real operator link.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mxd_actors::clock::unix_now_ms;
use mxd_actors::scan::ScanMsg;
use mxd_core::config::ScanSection;
use mxd_core::executor::{Command, FlightState, Notice, Output};
use mxd_core::intent::Intent;
use mxd_core::scan::ScanConfig;
use mxd_ground::{Fault, GroundConfig, GroundHandle, GroundServer};
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl::Scenario;
use mxd_sitl::detector::Sighting;
use mxd_sitl_runner::station::{Station, accepted};
use tokio::net::UdpSocket;

use crate::tree::{FLIGHT, Rig, Setup};

/// Between the survey's first two waypoints, a little south of the leg.
const TARGET: (f64, f64) = (-35.36290, 149.16680);

/// The reference ground server on loopback, its database in a fresh
/// scratch folder named after `test`.
async fn ground(test: &str) -> GroundHandle {
    let dir = std::env::temp_dir().join(format!("mxd-tests/{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts")
}

/// A daemon with a scan controller (feed on a free port) and a mission
/// client talking to `server`.
async fn rig(test: &str, server: String) -> Rig {
    rig_with(test, server, |_| {}, Scenario::default()).await
}

/// As [`rig`], with the scan rules changed by `rules` and the simulated
/// vehicle running `scenario`.
async fn rig_with(
    test: &str,
    server: String,
    rules: impl FnOnce(&mut ScanConfig) + Send + 'static,
    scenario: Scenario,
) -> Rig {
    Rig::start(
        test,
        Setup {
            scenario,
            tweak: Box::new(move |loaded| {
                loaded.config.executor.bit.require_scan_controller = true;
                let mut scan = ScanSection {
                    feed: "127.0.0.1:0".into(),
                    ..ScanSection::default()
                };
                // The vehicle runs 20x faster than the wall clock: follow
                // updates as fast as the test sends sightings.
                scan.rules.follow_update_interval = Duration::from_millis(100);
                rules(&mut scan.rules);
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
    let r = station.launch("targets e2e").await.unwrap();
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
    let server = ground("targets-ground").await;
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
        .find_map(|n| match n.output {
            Output::Command(Command::UploadMission { plan, .. }) => Some(plan),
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
    let server = ground("targets-follow").await;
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
            .filter_map(|n| match n.output {
                Output::Notice(Notice::Alert(a)) => Some(a.message),
                _ => None,
            })
            .collect::<Vec<_>>()
    );
    station.stop().await;
    rig.stop().await;
}

/// The mission's exclusion circle (`config/missions/copter-survey.json`).
const EXCLUSION: (f64, f64) = (-35.3616422, 149.1668842);

fn uploads(rig: &Rig) -> usize {
    rig.notices()
        .iter()
        .filter(|n| matches!(n.output, Output::Command(Command::UploadMission { .. })))
        .count()
}

/// The event seq and candidate id of the candidate shown at `at`.
async fn candidate_at(station: &Station, at: (f64, f64)) -> (u64, String) {
    let r = station
        .wait_for("target candidate", Duration::from_secs(10), |e| {
            matches!(e, OutboundEvent::TargetCandidate(c) if (c.lat_deg - at.0).abs() < 1e-7 && c.status == "candidate")
        })
        .await
        .unwrap();
    let OutboundEvent::TargetCandidate(c) = r.event else {
        unreachable!()
    };
    (r.seq, c.candidate_id)
}

/// Sights `track` at `at`, waits for its candidate and confirms it; the
/// scan controller takes the confirm, and the executor's verdict on the
/// middle waypoint comes as an alert when it refuses it.
async fn confirm_at(rig: &Rig, station: &Station, feed: SocketAddr, track: u64, at: (f64, f64)) {
    let before = station.log.lock().unwrap().events.len();
    sight(feed, track, at).await;
    let (seq, candidate_id) = candidate_at(station, at).await;
    assert!(seq as usize > before);
    let r = station
        .command(Action::ConfirmTarget { candidate_id }, "inspect it")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}; states {:?}", rig.states());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn middle_waypoints_outside_the_fences_are_refused_and_the_mission_goes_on() {
    use mxd_core::executor::AlertKind;
    let server = ground("targets-fence").await;
    let rig = rig("targets-fence", server.base_url()).await;
    let feed = feed_addr(&rig).await;
    let station = launch(&rig).await;
    let uploaded = uploads(&rig);
    let refused = |n: usize| {
        let rig = &rig;
        async move {
            let deadline = Instant::now() + Duration::from_secs(5);
            loop {
                let a = rig.alerts(AlertKind::HintRejected);
                if a.len() >= n {
                    return a[n - 1].clone();
                }
                assert!(Instant::now() < deadline, "no refusal {n}: {a:?}");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    };

    // 100 m south of the inclusion fence's southern edge.
    confirm_at(&rig, &station, feed, 21, (-35.3650, 149.1668)).await;
    let reason = refused(1).await;
    assert!(reason.contains("outside the inclusion fence"), "{reason}");
    // The exclusion circle's centre.
    confirm_at(&rig, &station, feed, 22, EXCLUSION).await;
    let reason = refused(2).await;
    assert!(
        reason.contains("inside exclusion fence geofences[1]"),
        "{reason}"
    );
    // Inside the fences, but straight across the exclusion circle from
    // where the vehicle is now.
    let here = {
        let link = rig.daemon().tree.peers.link_handle().expect("link");
        link.telemetry().borrow().position.expect("position")
    };
    let beyond = {
        let (dn, de) = (
            (EXCLUSION.0 - here.lat_deg) * 111_320.0,
            (EXCLUSION.1 - here.lon_deg) * 111_320.0 * EXCLUSION.0.to_radians().cos(),
        );
        let k = 60.0 / dn.hypot(de);
        (
            EXCLUSION.0 + (EXCLUSION.0 - here.lat_deg) * k,
            EXCLUSION.1 + (EXCLUSION.1 - here.lon_deg) * k,
        )
    };
    confirm_at(&rig, &station, feed, 23, beyond).await;
    let reason = refused(3).await;
    assert!(
        reason.contains("crosses exclusion fence geofences[1]"),
        "{reason}"
    );

    // Each refusal reached the operator with its reason, nothing was
    // uploaded, and the original mission was flown to the end.
    station
        .wait_state("DONE", FLIGHT)
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    let shown = station
        .log
        .lock()
        .unwrap()
        .events
        .iter()
        .filter(|r| matches!(&r.event, OutboundEvent::Alert { message, .. } if message.contains("refused") && message.contains("mission goes on unchanged")))
        .count();
    assert_eq!(shown, 3);
    assert_eq!(uploads(&rig), uploaded, "no patch was uploaded");
    assert!(
        !rig.intents()
            .iter()
            .any(|i| matches!(i, Intent::SetCurrent { .. } | Intent::ReturnToLaunch)),
        "{:?}",
        rig.intents()
    );
    station.stop().await;
    rig.stop().await;
}

/// Waits until the executor has resumed the route `n` times (an info
/// alert, a patch, AUTO again); returns the alerts.
async fn resumed(rig: &Rig, n: usize) -> Vec<String> {
    use mxd_core::executor::AlertKind;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let ended = rig.alerts(AlertKind::TargetFollowEnded);
        let autos = rig
            .intents()
            .iter()
            .filter(|i| matches!(i, Intent::SetMode(mxd_core::telemetry::FlightMode::Auto)))
            .count();
        // One AUTO for the mission's start, one per resume.
        if ended.len() >= n && autos > n {
            return ended;
        }
        assert!(
            Instant::now() < deadline,
            "resume {n} missing: ended {ended:?}; intents {:?}",
            rig.intents()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_follow_ended_by_a_lost_target_or_by_its_timeout_resumes_the_route() {
    let server = ground("targets-lost").await;
    let rig = rig_with(
        "targets-lost",
        server.base_url(),
        |rules| {
            // Wall time, against a vehicle 20x faster.
            rules.lost_after = Duration::from_millis(800);
            rules.follow_timeout = Duration::from_millis(1_500);
        },
        // Two follows make a long flight: a battery that lasts it.
        toml::from_str("[battery]\ncapacity_mah = 10000.0\n").unwrap(),
    )
    .await;
    let feed = feed_addr(&rig).await;
    let station = launch(&rig).await;

    // Lost: seen twice, then never again.
    sight(feed, 31, TARGET).await;
    let id = candidate(&station).await;
    let r = station
        .command(Action::Follow { candidate_id: id }, "follow it")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    sight(feed, 31, (TARGET.0, TARGET.1 + 0.0001)).await;
    let ended = resumed(&rig, 1).await;
    assert!(ended[0].contains("the target was lost"), "{ended:?}");

    // Timed out: seen all along, the follow ends at follow_timeout.
    let second = (TARGET.0 + 0.0006, TARGET.1);
    sight(feed, 32, second).await;
    let (_, candidate_id) = candidate_at(&station, second).await;
    let r = station
        .command(Action::Follow { candidate_id }, "follow the other one")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    let sighting = tokio::spawn(async move {
        for _ in 0..40 {
            sight(feed, 32, second).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    let ended = resumed(&rig, 2).await;
    assert!(ended[1].contains("the follow timed out"), "{ended:?}");
    sighting.abort();

    // Both resumes went on with the route to the end, no RTL.
    station
        .wait_state("DONE", FLIGHT)
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    assert!(
        !rig.intents().contains(&Intent::ReturnToLaunch),
        "{:?}; alerts {:?}",
        rig.intents(),
        rig.notices()
            .into_iter()
            .filter_map(|n| match n.output {
                Output::Notice(Notice::Alert(a)) => Some(a.message),
                _ => None,
            })
            .collect::<Vec<_>>()
    );
    let shown = station
        .log
        .lock()
        .unwrap()
        .events
        .iter()
        .filter(|r| matches!(&r.event, OutboundEvent::Alert { message, .. } if message.contains("target-follow ended")))
        .count();
    assert_eq!(shown, 2, "the operator was told each time");
    station.stop().await;
    rig.stop().await;
}

/// The executor actor panics right after a middle-waypoint patch reached
/// the vehicle: the one the tree starts again adopts the flight against
/// the patched mission (the flight record), so every progress it reports
/// names the patched plan's waypoint and the flight lands to DONE.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_executor_restarted_after_a_patch_adopts_the_patched_mission() {
    let server = ground("targets-restart").await;
    let rig = rig("targets-restart", server.base_url()).await;
    let feed = feed_addr(&rig).await;
    let station = launch(&rig).await;
    sight(feed, 7, TARGET).await;
    let id = candidate(&station).await;
    let link = rig.daemon().tree.peers.link_handle().expect("link");
    let r = station
        .command(Action::ConfirmTarget { candidate_id: id }, "inspect it")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    let since = Instant::now();
    while patch_set_current(&rig)
        .is_none_or(|i| link.telemetry().borrow().mission_current != Some(i))
    {
        assert!(
            since.elapsed() < Duration::from_secs(10),
            "{:?}",
            rig.intents()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let patch = rig
        .notices()
        .into_iter()
        .rev()
        .find_map(|n| match n.output {
            Output::Command(Command::UploadMission { plan, .. }) => Some(plan),
            _ => None,
        })
        .expect("a patch upload");
    let crashed_at = rig.notices().len();
    let executor = rig.daemon().tree.peers.executor().expect("executor");
    executor
        .cast(mxd_actors::executor::ExecutorMsg::Crash(
            "after the patch".into(),
        ))
        .unwrap();
    station
        .wait_state("DONE", FLIGHT)
        .await
        .unwrap_or_else(|e| panic!("{e}; states {:?}", rig.states()));
    let after = &rig.notices()[crashed_at..];
    let adopted: Vec<String> = after
        .iter()
        .filter_map(|n| match &n.output {
            Output::Notice(Notice::Alert(a))
                if a.kind == mxd_core::executor::AlertKind::Adopted =>
            {
                Some(a.message.clone())
            }
            _ => None,
        })
        .collect();
    assert!(
        adopted.iter().any(|m| m.contains("last uploaded")),
        "{adopted:?}"
    );
    let progress: Vec<(u16, Option<u32>)> = after
        .iter()
        .filter_map(|n| match n.output {
            Output::Notice(Notice::MissionProgress {
                plan_index,
                waypoint_id,
            }) => Some((plan_index, waypoint_id)),
            _ => None,
        })
        .collect();
    assert!(!progress.is_empty());
    for (index, id) in &progress {
        let want = patch
            .items
            .get(usize::from(*index))
            .and_then(|i| i.waypoint_id());
        assert_eq!(*id, want, "progress at plan item {index}: {progress:?}");
    }
    assert!(
        rig.states().contains(&FlightState::Land),
        "{:?}",
        rig.states()
    );
    station.stop().await;
    rig.stop().await;
}
