//! Targets on real ArduCopter and ArduPlane SITL
//! (`../shared/autopilots/ardupilot`, or `$MXD_AUTOPILOTS`): the daemon
//! process with its scan controller fed by a detector the test plays from
//! the vehicle's reported position, its mission client talking to the
//! reference ground server on loopback, and a scripted station on the
//! operator link. In one flight each: a confirmed static target becomes a
//! middle waypoint the vehicle flies to before the rest of the route
//! (confirm → MISSION_CURRENT on the new item is printed), then a moving
//! target is followed (GUIDED repositions; a plane's loiter centre) and,
//! released or lost, the original route is resumed from where the vehicle
//! is, in AUTO, with no RTL, to DONE; the confirmed target reaches the
//! ground server in the post-flight diff exactly once.
//!
//! What the vehicle did is read on its second MAVLink port (a ground
//! station, which is also a plane's pilot), not from the daemon.
//!
//! Built with `--features real-autopilots` (`just test-ardupilot`); fails
//! with the path it looked in when the binaries are missing, never skips.
//! Instances from `MXD_SITL_FIRST_INSTANCE` (default 20) upwards.

#![cfg(feature = "real-autopilots")]

use std::path::Path;
use std::time::{Duration, Instant};

use mxd_core::executor::Variant;
use mxd_core::geofence::FenceSet;
use mxd_core::mission::build::{build_plan, first_nav_index_from};
use mxd_core::mission::{Mission, MissionPlan};
use mxd_core::position::LatLon;
use mxd_core::telemetry::FlightMode;
use mxd_ground::{GroundConfig, GroundServer};
use mxd_operator::{Action, OutboundEvent};
use mxd_sitl_runner::station::{Station, accepted};

mod common;
use common::ardupilot::{ArduPilot, Vehicle};
use common::pilot::{Pilot, Sample};
use common::targets::{Detector, free_udp, spawn, write_config};
use common::{free_port, signer};

/// How one vehicle's flight is shaped.
#[derive(Clone, Copy, Debug)]
struct Profile {
    vehicle: Vehicle,
    speedup: f64,
    /// The static target is this far to the side of the vehicle, where a
    /// camera looking down and out sees it.
    target_offset_m: f64,
    /// The vehicle must come this close to the static target and to each
    /// fly-through waypoint (ArduPlane's WP_RADIUS is 50 m)...
    reached_m: f64,
    /// ...and this close to a loiter waypoint's centre (a plane circles it
    /// at WP_LOITER_RAD, 80 m).
    loiter_m: f64,
    /// The follow holds the altitude it began at, within this.
    follow_alt_m: f64,
    /// The moving target: its speed (sim time), heading, how long it is
    /// followed (sim seconds), how close the vehicle must be to it then.
    mover_m_s: f64,
    mover_bearing_deg: f64,
    follow_s: f64,
    follow_near_m: f64,
    /// How the follow ends.
    end: End,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum End {
    Release,
    Lost,
}

/// Sightings are sent this often (wall time), as a detector at 5 Hz.
const SIGHTING_EVERY: Duration = Duration::from_millis(200);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arducopter_middle_waypoint_then_follow_release_resumes_the_route() {
    fly(Profile {
        vehicle: Vehicle::Copter,
        speedup: 5.0,
        target_offset_m: 25.0,
        reached_m: 6.0,
        loiter_m: 6.0,
        follow_alt_m: 3.0,
        mover_m_s: 4.0,
        mover_bearing_deg: 135.0,
        follow_s: 24.0,
        follow_near_m: 20.0,
        end: End::Release,
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_arduplane_middle_waypoint_then_follow_lost_resumes_the_route() {
    fly(Profile {
        vehicle: Vehicle::Plane,
        speedup: 5.0,
        target_offset_m: 150.0,
        reached_m: 70.0,
        loiter_m: 95.0,
        follow_alt_m: 15.0,
        mover_m_s: 8.0,
        mover_bearing_deg: 90.0,
        follow_s: 40.0,
        follow_near_m: 150.0,
        end: End::Lost,
    })
    .await;
}

async fn fly(p: Profile) {
    let started = Instant::now();
    let name = format!("{:?}", p.vehicle).to_lowercase();
    let dir = std::env::temp_dir().join(format!("mxd-real-targets-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let ground = GroundServer::start(GroundConfig::loopback(dir.join("ground.sqlite")))
        .await
        .expect("ground server starts");
    let sitl = ArduPilot::start(p.vehicle, p.speedup, &dir);
    let config = write_config(&dir, p.vehicle, "250ms", "3s");
    let loaded = mxd::load::load(&config, None).expect("the test's configuration loads");
    let variant = loaded.config.executor.variant;
    let mission = loaded.mission.clone();
    let plan = build_plan(&mission, variant);
    let feed = free_udp();
    let port = free_port();
    let mut daemon = spawn(
        &dir,
        &config,
        &sitl.connection(),
        port,
        feed,
        &ground.base_url(),
    );
    let context = format!(
        "daemon log {}, autopilot log {}",
        dir.join("mxd.log").display(),
        sitl.log_path().display()
    );
    let url = format!("ws://127.0.0.1:{port}/");
    let station = loop {
        match Station::connect(&url, signer(&dir)).await {
            Ok(s) => break s,
            Err(_) => tokio::time::sleep(Duration::from_millis(300)).await,
        }
    };
    let pilot = Pilot::connect(&sitl.gcs_connection()).await;
    if p.vehicle == Vehicle::Plane {
        // The bench set-up `mxd-sitl fly` gives a plane: RTL flies the
        // mission's own landing sequence (ArduPlane refuses to arm with a
        // DO_LAND_START otherwise).
        pilot.set_param("RTL_AUTOLAND", 2.0).await;
    }
    let detector = Detector::new(feed).await;

    let bit = station.wait_state("BIT_OK", Duration::from_secs(240)).await;
    assert!(bit.is_ok(), "{bit:?}; {context}");
    if p.vehicle == Vehicle::Copter {
        let r = station.launch("real targets").await.unwrap();
        assert!(accepted(&r), "{r:?}");
    } else {
        let wait = station
            .wait_state("WAIT_AUTO", Duration::from_secs(120))
            .await;
        assert!(wait.is_ok(), "{wait:?}; {context}");
        pilot.arm_and_auto().await;
    }
    let fly = station
        .wait_state("FLY_MISSION", Duration::from_secs(180))
        .await;
    assert!(fly.is_ok(), "{fly:?}; {context}");

    // 1. A static target beside the first leg, confirmed: the middle waypoint.
    let wp2 = item_of(&plan, 2);
    pilot
        .wait_for("on the leg to waypoint 2", Duration::from_secs(120), |t| {
            t.mission_current == Some(wp2)
        })
        .await;
    let here = pilot.position().expect("a position");
    let heading = here.bearing_deg(&waypoint(&mission, 2));
    let target = here.destination(heading + 90.0, p.target_offset_m);
    let id = sight_until_candidate(&station, &detector, 1, target, None).await;
    let (middle, patched) = middle_item(&mission, variant, here, target, 1);
    let wp2_patched = item_of(&patched, 2);
    let before = pilot.telemetry().mission_current;
    assert_ne!(
        before,
        Some(middle),
        "the middle waypoint's index must differ from the current item to be seen"
    );
    let confirmed_at = Instant::now();
    let confirmed_unix_us = mxd_link::tlog::unix_now_us();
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
    pilot
        .wait_for(
            "MISSION_CURRENT on the middle waypoint",
            Duration::from_secs(10),
            |t| t.mission_current == Some(middle),
        )
        .await;
    let latency = confirmed_at.elapsed();
    eprintln!(
        "{name}: operator confirm -> MISSION_CURRENT on the middle waypoint (plan item {middle}, \
         was {before:?}), seen on the ground-station port: {} ms",
        latency.as_millis()
    );
    assert!(latency < Duration::from_secs(2), "{latency:?}");
    pilot
        .wait_for("the middle waypoint passed", Duration::from_secs(90), |t| {
            t.mission_current.is_some_and(|c| c > middle)
        })
        .await;
    let flown = pilot.since(confirmed_at);
    let nearest = closest(&flown, target);
    eprintln!("{name}: closest to the confirmed target: {nearest:.1} m");
    assert!(
        nearest <= p.reached_m,
        "the vehicle came no closer than {nearest:.1} m to the middle waypoint; {context}"
    );
    // Then the rest of the route: waypoint 2 itself.
    let wp2_at = waypoint(&mission, 2);
    pilot
        .wait_for("waypoint 2 passed", Duration::from_secs(90), |t| {
            t.mission_current.is_some_and(|c| c > wp2_patched)
        })
        .await;
    let at_wp2 = closest_after(&pilot.since(confirmed_at), wp2_at, |s| {
        s.mission_current.is_some_and(|c| c > middle)
    });
    assert!(
        at_wp2 <= p.reached_m,
        "after the middle waypoint the route went on to waypoint 2: closest {at_wp2:.1} m"
    );

    // 2. A moving target, followed, then released or lost.
    let start = pilot.position().expect("a position");
    let heading = start.bearing_deg(&waypoint(&mission, 3));
    let mover_start = start.destination(heading + 90.0, p.target_offset_m / 2.0);
    let mover = |since: Instant| {
        let sim_s = since.elapsed().as_secs_f64() * p.speedup;
        mover_start.destination(p.mover_bearing_deg, p.mover_m_s * sim_s)
    };
    let moving_since = Instant::now();
    let mover_id = sight_until_candidate(
        &station,
        &detector,
        2,
        mover_start,
        Some((&id, &|| mover(moving_since))),
    )
    .await;
    let r = station
        .command(
            Action::Follow {
                candidate_id: mover_id,
            },
            "follow it",
        )
        .await
        .unwrap();
    assert!(accepted(&r), "{r:?}");
    let follow_started = Instant::now();
    let follow_wall = Duration::from_secs_f64(p.follow_s / p.speedup);
    let mut guided = false;
    while follow_started.elapsed() < follow_wall {
        detector.sight(2, "vehicle", mover(moving_since)).await;
        guided |= pilot.telemetry().mode == Some(FlightMode::Guided);
        tokio::time::sleep(SIGHTING_EVERY).await;
    }
    let follow_alts: Vec<f64> = pilot
        .since(follow_started)
        .iter()
        .filter_map(|s| s.alt_rel_m)
        .collect();
    let (low, high) = follow_alts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), a| {
            (l.min(*a), h.max(*a))
        });
    let began_alt = follow_alts
        .first()
        .copied()
        .expect("altitudes while following");
    eprintln!(
        "{name}: altitude while following {low:.1}..{high:.1} m above home (began at {began_alt:.1} m)"
    );
    assert!(
        began_alt - low <= p.follow_alt_m && high - began_alt <= p.follow_alt_m,
        "the follow did not hold the vehicle's altitude: {low:.1}..{high:.1} m from {began_alt:.1} m"
    );
    let last_target = mover(moving_since);
    let there = pilot.position().expect("a position");
    let apart = there.distance_m(&last_target);
    let moved = start.distance_m(&there);
    eprintln!(
        "{name}: after {:.0} sim s of follow the vehicle is {apart:.0} m from the target, \
         {moved:.0} m from where the follow began",
        p.follow_s
    );
    assert!(guided, "the vehicle never showed GUIDED while following");
    // One reposition to where the target was first seen would leave the
    // vehicle near there; it went on with the target.
    let driven = p.mover_m_s * p.follow_s;
    assert!(
        moved >= 0.6 * driven,
        "the vehicle moved {moved:.0} m while the target drove {driven:.0} m; {context}"
    );
    assert!(
        apart <= p.follow_near_m,
        "the vehicle is {apart:.0} m from the followed target; {context}"
    );
    let ended_at = Instant::now();
    match p.end {
        End::Release => {
            let r = station.command(Action::Release, "done").await.unwrap();
            assert!(accepted(&r), "{r:?}");
        }
        End::Lost => {
            // No more sightings: lost after the scan controller's lost_after.
        }
    }
    pilot
        .wait_for("AUTO again", Duration::from_secs(30), |t| {
            t.mode == Some(FlightMode::Auto)
        })
        .await;
    let resumed_after = ended_at.elapsed();
    let here = pilot.position().expect("a position");
    let (resume_item, _) = resume_item(&mission, variant, here, 2);
    pilot
        .wait_for(
            "MISSION_CURRENT on the resumed route's first item",
            Duration::from_secs(10),
            |t| t.mission_current == Some(resume_item),
        )
        .await;
    eprintln!(
        "{name}: follow ended ({:?}) -> AUTO again after {} ms; what the vehicle showed since \
         the follow began:\n{}",
        p.end,
        resumed_after.as_millis(),
        changes(&pilot.since(follow_started), follow_started)
    );

    // 3. The rest of the route from where the vehicle is, to DONE.
    let done = station.wait_state("DONE", Duration::from_secs(300)).await;
    assert!(done.is_ok(), "{done:?}; {context}");
    let after = pilot.since(ended_at);
    assert!(
        !pilot
            .since(confirmed_at)
            .iter()
            .any(|s| s.mode == Some(FlightMode::Rtl)),
        "the vehicle was sent home; {context}"
    );
    for w in mission.waypoints.iter().filter(|w| w.id >= 3) {
        let d = closest(&after, w.location.lat_lon());
        let id = w.id;
        let within = if w.hold.is_zero() {
            p.reached_m
        } else {
            p.loiter_m
        };
        assert!(
            d <= within,
            "waypoint {id} not flown after the follow: closest {d:.1} m; {context}"
        );
    }
    {
        let log = station.log.lock().unwrap();
        let rtl = log.events.iter().find(|r| {
            matches!(&r.event, OutboundEvent::Alert { message, .. }
                if message.contains("RTL") || message.contains("cannot be resumed"))
        });
        assert!(rtl.is_none(), "{rtl:?}");
    }

    // 4. The confirmed target in the post-flight diff, applied once.
    let records = ground.key_records().unwrap();
    assert_eq!(records.len(), 1, "{records:?}");
    assert_eq!(records[0].applications, 1, "{records:?}");
    let receipt = records[0].receipt.clone().expect("acknowledged");
    assert_eq!(receipt.created, 1, "only the confirmed target: {receipt:?}");
    let objects = objects_near(ground.local_addr().port(), target).await;
    assert!(
        objects.contains("\"vehicle\""),
        "the confirmed target is on the server's map: {objects}"
    );

    station.stop().await;
    let pid = daemon.id().to_string();
    std::process::Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap();
    assert_eq!(daemon.wait().unwrap().code(), Some(0));
    common::assert_flight_safe(&dir.join("data"), &config, p.speedup);
    let wire = on_the_wire(&dir.join("data"), confirmed_unix_us, middle);
    eprintln!("{name}: confirm -> MISSION_CURRENT as the daemon's link saw it (its tlog): {wire}");
    ground.stop().await;
    drop(sitl);
    eprintln!(
        "{name}: flight done in {:.0} s wall at speed-up {}",
        started.elapsed().as_secs_f64(),
        p.speedup
    );
}

/// Sends sightings of `track` (at `at`, or where `moving` says) until the
/// station shows a new candidate (other than `not`); its id.
async fn sight_until_candidate(
    station: &Station,
    detector: &Detector,
    track: u64,
    at: LatLon,
    moving: Option<(&str, &dyn Fn() -> LatLon)>,
) -> String {
    let not = moving.map(|(id, _)| id.to_string());
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let here = moving.map_or(at, |(_, f)| f());
        detector.sight(track, "vehicle", here).await;
        let found = station
            .log
            .lock()
            .unwrap()
            .events
            .iter()
            .find_map(|r| match &r.event {
                OutboundEvent::TargetCandidate(c)
                    if c.status == "candidate" && Some(&c.candidate_id) != not.as_ref() =>
                {
                    Some(c.candidate_id.clone())
                }
                _ => None,
            });
        if let Some(id) = found {
            return id;
        }
        assert!(
            Instant::now() < deadline,
            "no target candidate for track {track}"
        );
        tokio::time::sleep(SIGHTING_EVERY).await;
    }
}

/// The plan index of waypoint `id`.
fn item_of(plan: &MissionPlan, id: u32) -> u16 {
    plan.items
        .iter()
        .position(|i| i.waypoint_id() == Some(id))
        .and_then(|i| u16::try_from(i).ok())
        .unwrap_or_else(|| panic!("waypoint {id} is not in the plan"))
}

fn waypoint(mission: &Mission, id: u32) -> LatLon {
    mission
        .waypoints
        .iter()
        .find(|w| w.id == id)
        .map(|w| w.location.lat_lon())
        .unwrap_or_else(|| panic!("no waypoint {id}"))
}

/// Where the middle waypoint sits in the patched plan the executor builds
/// for a target while the vehicle flies to waypoint number `next` (0-based).
fn middle_item(
    mission: &Mission,
    variant: Variant,
    here: LatLon,
    target: LatLon,
    next: usize,
) -> (u16, MissionPlan) {
    let at = |l: LatLon| {
        mxd_core::position::Location::new(
            l.lat_deg,
            l.lon_deg,
            30.0,
            mxd_core::position::AltFrame::Relative,
        )
    };
    let patched = mxd_core::patch::insert_middle_waypoint(
        mission,
        next,
        at(here),
        at(target),
        &FenceSet::new(&mission.fences),
        &mxd_core::mission::MissionLimits::default(),
    )
    .expect("the target is a valid middle waypoint");
    let plan = build_plan(&patched, variant);
    let first = usize::from(variant == Variant::FixedWing);
    (first_nav_index_from(&plan, first).unwrap(), plan)
}

/// Where the resumed route's first item sits in the plan the executor
/// builds when a follow ends before waypoint number `next` (0-based).
fn resume_item(
    mission: &Mission,
    variant: Variant,
    here: LatLon,
    next: usize,
) -> (u16, MissionPlan) {
    let resumed = mxd_core::patch::resume_after_follow(
        mission,
        next,
        mxd_core::position::Location::new(
            here.lat_deg,
            here.lon_deg,
            30.0,
            mxd_core::position::AltFrame::Relative,
        ),
        &FenceSet::new(&mission.fences),
        &mxd_core::mission::MissionLimits::default(),
    )
    .expect("the route can be resumed from here");
    let plan = build_plan(&resumed, variant);
    let first = usize::from(variant == Variant::FixedWing);
    (first_nav_index_from(&plan, first).unwrap(), plan)
}

/// The mode and MISSION_CURRENT changes, one a line, with their time.
fn changes(samples: &[Sample], since: Instant) -> String {
    let mut last = None;
    let mut lines = Vec::new();
    for s in samples {
        let now = (s.mode, s.mission_current);
        if last != Some(now) {
            last = Some(now);
            lines.push(format!(
                "  +{:>6} ms  {:?}  item {:?}",
                s.at.duration_since(since).as_millis(),
                s.mode,
                s.mission_current
            ));
        }
    }
    lines.join("\n")
}

fn closest(samples: &[Sample], to: LatLon) -> f64 {
    closest_after(samples, to, |_| true)
}

/// The closest the vehicle came to `to`, from the first sample `from` picks on.
fn closest_after(samples: &[Sample], to: LatLon, from: impl Fn(&Sample) -> bool) -> f64 {
    let start = samples.iter().position(from).unwrap_or(samples.len());
    samples[start..]
        .iter()
        .filter_map(|s| s.position)
        .map(|p| p.distance_m(&to))
        .fold(f64::INFINITY, f64::min)
}

/// From the operator's confirm (`since_us`) to the vehicle's MISSION_CURRENT
/// on plan item `middle`, step by step as the daemon's tlog has it.
fn on_the_wire(data: &Path, since_us: u64, middle: u16) -> String {
    use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};
    let tlog = std::fs::read_dir(data)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "tlog"))
        .expect("the daemon wrote a tlog");
    let mut steps: Vec<(&str, u64)> = Vec::new();
    for r in mxd_link::tlog::read_tlog(&tlog).unwrap() {
        if r.unix_us < since_us {
            continue;
        }
        let mut parser = mxd_link::frame::FrameParser::new();
        parser.push(&r.frame);
        while let Some(frame) = parser.next_frame() {
            let Ok((h, msg)) = frame.result else { continue };
            let vehicle = h.component_id == 1;
            let step = match msg {
                MavMessage::MISSION_COUNT(_) if !vehicle => "MISSION_COUNT sent",
                MavMessage::MISSION_ACK(_) if vehicle => "MISSION_ACK received",
                MavMessage::COMMAND_LONG(c)
                    if !vehicle && c.command == MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT =>
                {
                    "DO_SET_MISSION_CURRENT sent"
                }
                MavMessage::COMMAND_INT(c)
                    if !vehicle && c.command == MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT =>
                {
                    "DO_SET_MISSION_CURRENT sent"
                }
                MavMessage::COMMAND_ACK(a)
                    if vehicle && a.command == MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT =>
                {
                    "its COMMAND_ACK received"
                }
                MavMessage::MISSION_CURRENT(m) if vehicle && m.seq == middle + 1 => {
                    "MISSION_CURRENT on the middle waypoint"
                }
                _ => continue,
            };
            if !steps.iter().any(|(s, _)| *s == step) {
                steps.push((step, r.unix_us));
            }
        }
        if steps
            .iter()
            .any(|(s, _)| *s == "MISSION_CURRENT on the middle waypoint")
        {
            break;
        }
    }
    steps
        .iter()
        .map(|(s, us)| format!("{s} +{:.1} ms", (us - since_us) as f64 / 1000.0))
        .collect::<Vec<_>>()
        .join(", ")
}

/// `GET /map-objects` around `at` on the ground server: the body.
async fn objects_near(port: u16, at: LatLon) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let d = 0.001;
    let path = format!(
        "/map-objects?bbox={},{},{},{}",
        at.lat_deg - d,
        at.lon_deg - d,
        at.lat_deg + d,
        at.lon_deg + d
    );
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut buf = String::new();
    s.read_to_string(&mut buf).await.unwrap();
    assert!(buf.starts_with("HTTP/1.1 200"), "{buf}");
    buf
}
