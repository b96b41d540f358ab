//! The daemon process killed with SIGKILL right after a middle-waypoint
//! patch reached the vehicle, and started again: the new process adopts
//! the mission the vehicle flies (the patched one, from the flight record
//! or, when the record cannot say, by reading the vehicle's list), so
//! every progress it reports names the patched plan's waypoint, it sees
//! the patched landing item as the landing, and the flight ends in DONE.
//! Read against the mission as loaded, the landing item of this patch is a
//! waypoint and the executor would never leave FLY_MISSION. A second
//! flight does the same with the record made unreadable after the kill.
//! Against the simulated copter.

use std::time::{Duration, Instant};

use mxd::station::{Station, accepted};
use mxd_core::executor::Variant;
use mxd_core::geofence::FenceSet;
use mxd_core::mission::build::{build_plan, first_nav_index_from, landing_index};
use mxd_core::mission::{Mission, MissionLimits, MissionPlan};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_ground::{GroundConfig, GroundServer};
use mxd_operator::{Action, OutboundEvent};

mod common;
use common::ardupilot::Vehicle;
use common::targets::{Detector, free_udp, spawn, write_config};
use common::{free_port, signer, simulated_copter};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_right_after_a_patch_then_restart_adopts_the_patched_mission() {
    fly("record", false).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_after_a_patch_with_the_record_corrupted_reads_the_vehicles_mission() {
    fly("corrupt", true).await;
}

async fn fly(name: &str, corrupt: bool) {
    let dir = std::env::temp_dir().join(format!("mxd-sigkill-patch-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ground = GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts");
    let sim = simulated_copter(10.0, 11).await;
    let config = write_config(&dir, Vehicle::Copter, "250ms", "3s");
    let loaded = mxd::load::load(&config, None).expect("the test's configuration loads");
    let mission = loaded.mission.clone();
    let plan = build_plan(&mission, Variant::Multirotor);
    let connect = format!("udpout:{}", sim.local_addr());
    let feed = free_udp();
    let port = free_port();
    let mut first = spawn(&dir, &config, &connect, port, feed, &ground.base_url());
    let url = format!("ws://127.0.0.1:{port}/");
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    };
    let detector = Detector::new(feed).await;
    let bit = station.wait_state("BIT_OK", Duration::from_secs(90)).await;
    assert!(bit.is_ok(), "{bit:?}");
    let r = station.command(Action::Launch, "sigkill patch").await;
    assert!(accepted(&r.unwrap()));
    let fly = station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await;
    assert!(fly.is_ok(), "{fly:?}");

    // On the leg to waypoint 4 (index 3), a target beside it is confirmed.
    let wp4 = item_of(&plan, 4);
    wait_sim(&sim, "on the leg to waypoint 4", |s| {
        s.mission_current == wp4 + 1
    })
    .await;
    let snap = sim.snapshot();
    let here = LatLon {
        lat_deg: snap.lat_deg,
        lon_deg: snap.lon_deg,
    };
    let heading = here.bearing_deg(&waypoint(&mission, 4));
    let target = here.destination(heading - 90.0, 25.0);
    let patched = patched_plan(&mission, here, target, 3);
    let patched_landing = landing_index(&patched, Variant::Multirotor).unwrap();
    let loaded_landing = landing_index(&plan, Variant::Multirotor).unwrap();
    assert!(
        patched_landing < loaded_landing
            && plan.items[usize::from(patched_landing)]
                .waypoint_id()
                .is_some(),
        "the patched landing item must be a waypoint of the loaded plan for the test to tell"
    );
    let id = sight_until_candidate(&station, &detector, target).await;
    let r = station
        .command(Action::ConfirmTarget { candidate_id: id }, "inspect it")
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    // The vehicle holds the patch and flies its middle waypoint (the link
    // makes it current at the list's ACK): kill the daemon at once. (The
    // count alone comes first: killed then, the vehicle keeps a list half
    // new, half old, as ArduPilot stores items as they arrive.)
    let count = u16::try_from(patched.items.len() + 1).unwrap();
    let middle = first_nav_index_from(&patched, 0).unwrap();
    wait_sim(&sim, "flying the patch's middle waypoint", |s| {
        s.mission_count == count && s.mission_current == middle + 1
    })
    .await;
    first.kill().unwrap();
    first.wait().unwrap();
    let record = dir.join("data").join(mxd::daemon::FLIGHT_RECORD);
    let text = std::fs::read_to_string(&record).expect("the flight record was written");
    let record_json: serde_json::Value = serde_json::from_str(&text).unwrap();
    eprintln!(
        "{name}: killed with the patch on board; record: upload under way = {}",
        !record_json["uploading"].is_null()
    );
    if corrupt {
        std::fs::write(&record, &text.as_bytes()[..text.len() / 2]).unwrap();
    }
    let events_before = station.log.lock().unwrap().events.len();
    std::fs::rename(dir.join("mxd.log"), dir.join("mxd-1.log")).unwrap();

    let mut second = spawn(&dir, &config, &connect, port, feed, &ground.base_url());
    let done = station.wait_state("DONE", Duration::from_secs(150)).await;
    let log = std::fs::read_to_string(dir.join("mxd.log")).unwrap_or_default();
    assert!(
        done.is_ok(),
        "{done:?}; daemon log {}",
        dir.join("mxd.log").display()
    );
    let after: Vec<OutboundEvent> = station.log.lock().unwrap().events[events_before..]
        .iter()
        .map(|r| r.event.clone())
        .collect();
    let states: Vec<&str> = after
        .iter()
        .filter_map(|e| match e {
            OutboundEvent::StateChanged { to, .. } => Some(to.as_str()),
            _ => None,
        })
        .collect();
    assert!(
        !states.iter().any(|s| *s == "ARMED" || *s == "TAKE_OFF"),
        "{states:?}"
    );
    assert!(states.contains(&"LAND"), "the landing was seen: {states:?}");
    let adopted: Vec<&str> = after
        .iter()
        .filter_map(|e| match e {
            OutboundEvent::Alert { alert, message, .. } if alert == "adopted" => {
                Some(message.as_str())
            }
            _ => None,
        })
        .collect();
    eprintln!("{name}: adoption said {adopted:#?}");
    assert!(
        adopted
            .iter()
            .any(|m| m.contains("last uploaded") || m.contains("the list it holds")),
        "adopted against the patched mission: {adopted:?}"
    );
    if corrupt {
        assert!(
            adopted.iter().any(|m| m.contains("unreadable")),
            "{adopted:?}"
        );
    }
    // Every progress the new process reported names the patched plan's
    // waypoint at that index.
    let progress = progress_lines(&log);
    assert!(!progress.is_empty(), "no progress after the restart");
    // (Read from the vehicle, the middle waypoint is none of the loaded
    // mission's and goes unnamed.)
    let named = |id: u32| !corrupt || mission.waypoints.iter().any(|w| w.id == id);
    for (index, waypoint) in &progress {
        let want = patched
            .items
            .get(usize::from(*index))
            .and_then(|i| i.waypoint_id())
            .filter(|id| named(*id));
        let want = format!("{want:?}");
        assert_eq!(
            waypoint, &want,
            "progress at plan item {index}: {progress:?}"
        );
    }
    eprintln!("{name}: progress after the restart {progress:?}");
    station.stop().await;
    let pid = second.id().to_string();
    std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap();
    assert_eq!(second.wait().unwrap().code(), Some(0));
    let _ = sim.stop().await;
}

async fn wait_sim(sim: &mxd_sitl::SimHandle, what: &str, ok: impl Fn(&mxd_sitl::Snapshot) -> bool) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ok(&sim.snapshot()) {
        assert!(
            Instant::now() < deadline,
            "never {what}: {:?}",
            sim.snapshot()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn sight_until_candidate(station: &Station, detector: &Detector, at: LatLon) -> String {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        detector.sight(1, "vehicle", at).await;
        let found = station
            .log
            .lock()
            .unwrap()
            .events
            .iter()
            .find_map(|r| match &r.event {
                OutboundEvent::TargetCandidate(c) if c.status == "candidate" => {
                    Some(c.candidate_id.clone())
                }
                _ => None,
            });
        if let Some(id) = found {
            return id;
        }
        assert!(Instant::now() < deadline, "no target candidate");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The plan the executor builds for a middle waypoint at `target` while
/// the vehicle at `here` flies to waypoint number `next` (0-based); the
/// items' kinds and waypoint ids do not depend on the exact positions.
fn patched_plan(mission: &Mission, here: LatLon, target: LatLon, next: usize) -> MissionPlan {
    let at = |l: LatLon| Location::new(l.lat_deg, l.lon_deg, 30.0, AltFrame::Relative);
    let patched = mxd_core::patch::insert_middle_waypoint(
        mission,
        next,
        at(here),
        at(target),
        &FenceSet::new(&mission.fences),
        &MissionLimits::default(),
    )
    .expect("the target is a valid middle waypoint");
    build_plan(&patched, Variant::Multirotor)
}

fn item_of(plan: &MissionPlan, id: u32) -> u16 {
    let i = plan.items.iter().position(|i| i.waypoint_id() == Some(id));
    u16::try_from(i.expect("the waypoint is in the plan")).unwrap()
}

fn waypoint(mission: &Mission, id: u32) -> LatLon {
    let w = mission.waypoints.iter().find(|w| w.id == id).unwrap();
    w.location.lat_lon()
}

/// The `mission progress` lines of a JSON log: (plan index, waypoint id as
/// `Some(n)` / `None`).
fn progress_lines(log: &str) -> Vec<(u16, String)> {
    log.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["message"] == "mission progress")
        .filter_map(|v| {
            let index = u16::try_from(v["plan_index"].as_u64()?).ok()?;
            let id = v["waypoint_id"].as_str()?.to_string();
            Some((index, id))
        })
        .collect()
}
