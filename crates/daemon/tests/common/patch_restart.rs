//! A daemon killed with SIGKILL right after a middle-waypoint patch, and
//! started again: the flight the test binaries `sigkill_patch` (simulated
//! copter) and `real_ardupilot` (real ArduCopter) fly alike. The vehicle is
//! read through [`Flyer`]: the simulated one's own state, or a real one's
//! second MAVLink port.

use std::time::{Duration, Instant};

use mxd_core::executor::Variant;
use mxd_core::geofence::FenceSet;
use mxd_core::mission::build::{build_plan, first_nav_index_from, landing_index};
use mxd_core::mission::{Mission, MissionLimits, MissionPlan};
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_ground::{GroundConfig, GroundServer};
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl_runner::station::{Station, accepted};

use super::ardupilot::{ArduPilot, Vehicle};
use super::pilot::Pilot;
use super::targets::{Detector, free_udp, spawn, write_config};
use super::{free_port, signer};

/// The vehicle flown, and how the test watches it.
pub enum Flyer {
    Sim(mxd_sitl::SimHandle),
    /// Real ArduPilot, watched on its ground-station port (which opens
    /// once the daemon is connected: [`Flyer::attach`]).
    Real(ArduPilot, Option<Pilot>),
}

impl Flyer {
    fn connection(&self) -> String {
        match self {
            Flyer::Sim(sim) => format!("udpout:{}", sim.local_addr()),
            Flyer::Real(ap, _) => ap.connection(),
        }
    }

    async fn attach(&mut self) {
        if let Flyer::Real(ap, pilot @ None) = self {
            *pilot = Some(Pilot::connect(&ap.gcs_connection()).await);
        }
    }

    fn pilot(&self) -> Option<&Pilot> {
        match self {
            Flyer::Real(_, pilot) => pilot.as_ref(),
            Flyer::Sim(_) => None,
        }
    }

    fn position(&self) -> LatLon {
        match self {
            Flyer::Sim(sim) => {
                let s = sim.snapshot();
                LatLon::new(s.lat_deg, s.lon_deg)
            }
            Flyer::Real(..) => self.pilot().and_then(Pilot::position).expect("a position"),
        }
    }

    /// The plan index flown (ArduCopter's home at seq 0 left out).
    fn current(&self) -> Option<u16> {
        match self {
            Flyer::Sim(sim) => sim.snapshot().mission_current.checked_sub(1),
            Flyer::Real(..) => self.pilot().and_then(|p| p.telemetry().mission_current),
        }
    }

    fn armed(&self) -> bool {
        match self {
            Flyer::Sim(sim) => sim.snapshot().armed,
            Flyer::Real(..) => self.pilot().is_some_and(|p| p.telemetry().armed),
        }
    }

    async fn wait(&self, what: &str, within: Duration, ok: impl Fn(&Flyer) -> bool) {
        let deadline = Instant::now() + within;
        while !ok(self) {
            assert!(
                Instant::now() < deadline,
                "never {what}: flying {:?}",
                self.current()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// Confirms a target beside the leg to waypoint 4, SIGKILLs the daemon as
/// soon as the vehicle flies the patch's middle waypoint, makes the flight
/// record unreadable if `corrupt`, starts the daemon again and judges what
/// it adopted: the patched mission's progress, its landing, DONE.
/// `speedup` is the vehicle's clock against the wall's, for the safety judge.
pub async fn fly(name: &str, mut flyer: Flyer, speedup: f64, corrupt: bool) {
    let dir = std::env::temp_dir().join(format!("mxd-sigkill-patch-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ground = GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts");
    let config = write_config(&dir, Vehicle::Copter, "250ms", "3s");
    let loaded = mxd::load::load(&config, None).expect("the test's configuration loads");
    let mission = loaded.mission.clone();
    let plan = build_plan(&mission, Variant::Multirotor);
    let connect = flyer.connection();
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
    flyer.attach().await;
    let detector = Detector::new(feed).await;
    let bit = station.wait_state("BIT_OK", Duration::from_secs(90)).await;
    assert!(bit.is_ok(), "{bit:?}");
    let r = station.launch("sigkill patch").await.unwrap();
    assert!(accepted(&r), "{r:?}");
    let fly = station
        .wait_state("FLY_MISSION", Duration::from_secs(60))
        .await;
    assert!(fly.is_ok(), "{fly:?}");

    // On the leg to waypoint 4 (index 3), a target beside it is confirmed.
    let wp4 = item_of(&plan, 4);
    flyer
        .wait("on the leg to waypoint 4", Duration::from_secs(180), |f| {
            f.current() == Some(wp4)
        })
        .await;
    let here = flyer.position();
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
    // makes it current at the list's ACK): kill the daemon at once. (Its
    // count alone comes first: killed then, the vehicle keeps a list half
    // new, half old, as ArduPilot stores items as they arrive.)
    let middle = first_nav_index_from(&patched, 0).unwrap();
    flyer
        .wait(
            "flying the patch's middle waypoint",
            Duration::from_secs(30),
            |f| f.current() == Some(middle),
        )
        .await;
    assert!(flyer.armed());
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
    let done = station.wait_state("DONE", Duration::from_secs(240)).await;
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
    super::assert_flight_safe(&dir.join("data"), &config, speedup);
    if let Flyer::Sim(sim) = flyer {
        let _ = sim.stop().await;
    }
}

pub async fn sight_until_candidate(station: &Station, detector: &Detector, at: LatLon) -> String {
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
