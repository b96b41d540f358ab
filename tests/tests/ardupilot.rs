//! Whole flights against real ArduPilot SITL (`arducopter`, `arduplane`
//! from `../shared/autopilots/ardupilot`), each flown on the simulated
//! vehicle too and held to the same judgement and state timeline: the
//! simulated vehicle must agree with ArduPilot, not with our client.
//!
//! Built only with `--features real-autopilots` (`just test-ardupilot`);
//! fails, never skips, when the binaries are missing. The index:

/// The sim harness: runner options, the wall bound, the assertions.
mod util;

/// Starting, numbering and killing real SITL; the ground station.
mod autopilots;

/// Scenarios flown on every peer.
mod scenarios;

/// The judgements shared by every peer.
mod judge;

/// Seeded chaos: the draw, and its real-autopilot leg.
mod chaos;
mod chaos_real;

use std::time::Duration;

use mxd_core::executor::{FlightState, Variant};
use mxd_core::intent::Intent;
use mxd_core::position::{AltFrame, LatLon, Location};
use mxd_sitl_runner::sitl::{LinkFaults, ScriptedHint, ScriptedOutage, SitlVehicle};

use autopilots::{RealVehicle, SPEEDUP};
use mxd_core::telemetry::{AutopilotKind, FlightMode};
use scenarios::{Peer, PushOut, Scenario, Takeover, fly_on};

/// Flies `scenario` on the simulated vehicle and on `real` at once.
async fn both(scenario: &Scenario, real: RealVehicle) -> (util::Flown, util::Flown) {
    tokio::join!(
        fly_on(scenario, Peer::Sim),
        fly_on(scenario, Peer::Real(real))
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_full_mission() {
    let s = Scenario::new("full", SitlVehicle::Copter);
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        judge::full_mission(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
    report_from_the_tlog(&real);
}

/// A ground station's tlog, not ours: pymavlink as the ground station
/// (system 255, its frames MAVLink 1, the vehicle's MAVLink 2) uploads a
/// mission with MISSION_ITEM, flies it on real ArduCopter and logs every
/// frame both ways as MAVProxy does (`tests/interop/gcs_flight.py`). `mxd
/// report` maps it from the tlog alone: the ground station's traffic left
/// out, the mission as uploaded, every reached item on the track.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ground_stations_tlog_of_a_real_arducopter_flight_maps_from_the_tlog_alone() {
    let sitl = autopilots::RealSitl::start(RealVehicle::ArduCopter, SPEEDUP);
    let port = sitl.connection().rsplit(':').next().unwrap().to_string();
    let dir = std::env::temp_dir().join(format!("mxd-tests/gcs-tlog-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let tlog = dir.join("gcs.tlog");
    let script = util::root().join("tests/interop/gcs_flight.py");
    let started = std::time::Instant::now();
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(format!("tcp:127.0.0.1:{port}"))
        .arg(&tlog)
        .arg("150")
        .output()
        .expect("python3 runs (pymavlink: `just deps`)");
    drop(sitl);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "gcs_flight.py: {said}");
    eprintln!(
        "the ground station flew real ArduCopter in {:.0} s: {}",
        started.elapsed().as_secs_f64(),
        said.trim()
    );
    let records = mxd_link::tlog::read_tlog(&tlog).unwrap();
    let v1 = records.iter().filter(|r| r.frame[0] == 0xFE).count();
    assert!(
        v1 > 10 && v1 < records.len(),
        "{v1} MAVLink 1 frames of {}",
        records.len()
    );
    let report_dir = dir.join("report");
    let report = mxd::report::from_tlog::write_tlog_report(
        &report_dir,
        &mxd::report::from_tlog::TlogReportInput {
            tlogs: vec![tlog],
            ..Default::default()
        },
    )
    .unwrap();
    eprintln!(
        "mxd report on the ground station's tlog: {}",
        report.summary
    );
    let summary = map_has_the_flight(&report_dir, 3);
    assert_eq!(
        summary["vehicle"]["system_id"], 1,
        "the vehicle, not the ground station"
    );
    assert_eq!(summary["modes"][0], "STABILIZE");
}

/// The report in `dir` maps the flight: a track with no (0, 0) sample,
/// at least `waypoints` waypoints all reached and within a few metres of
/// the track, and every reached item too; returns the summary.
fn map_has_the_flight(dir: &std::path::Path, waypoints: usize) -> serde_json::Value {
    let read = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
    };
    let geojson = read("flight.geojson");
    let features = geojson["features"].as_array().unwrap();
    let track: Vec<LatLon> = features
        .iter()
        .find(|f| f["properties"]["layer"] == "flown_track")
        .expect("a track")["geometry"]["coordinates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| LatLon::new(c[1].as_f64().unwrap(), c[0].as_f64().unwrap()))
        .collect();
    assert!(track.len() > 100, "{} samples", track.len());
    assert!(
        track.iter().all(|p| p.lat_deg != 0.0 || p.lon_deg != 0.0),
        "a (0, 0) sample on the map"
    );
    let off_track = |at: LatLon| {
        track
            .iter()
            .map(|p| p.distance_m(&at))
            .fold(f64::INFINITY, f64::min)
    };
    let shown: Vec<&serde_json::Value> = features
        .iter()
        .filter(|f| f["properties"]["layer"] == "waypoint")
        .collect();
    assert!(
        shown.len() >= waypoints,
        "the mission's waypoints: {shown:?}"
    );
    for w in &shown {
        let c = &w["geometry"]["coordinates"];
        let at = LatLon::new(c[1].as_f64().unwrap(), c[0].as_f64().unwrap());
        assert_eq!(w["properties"]["reached"], true, "{w}");
        assert!(
            off_track(at) < 5.0,
            "waypoint {w} {:.1} m off the track",
            off_track(at)
        );
    }
    let summary = read("summary.json");
    let reached = summary["items_reached"].as_array().unwrap();
    assert!(reached.len() >= waypoints, "{reached:?}");
    for r in reached {
        let at = LatLon::new(r["lat"].as_f64().unwrap(), r["lon"].as_f64().unwrap());
        assert!(
            off_track(at) < 5.0,
            "reached item {r} {:.1} m off the track",
            off_track(at)
        );
    }
    assert_eq!(summary["mission_from"], "tlog");
    assert!(dir.join("map.svg").is_file());
    summary
}

/// `mxd report` on the tlog real ArduCopter's flight left, with nothing
/// but the tlog: the mission as uploaded, a track with no (0, 0) sample
/// (ArduPilot sends them before its EKF has an origin), and every item the
/// autopilot reported reached on the map within a few metres of the track.
fn report_from_the_tlog(f: &util::Flown) {
    let out = f.result.report_dir.join("from-tlog");
    let report = mxd::report::from_tlog::write_tlog_report(
        &out,
        &mxd::report::from_tlog::TlogReportInput {
            tlogs: vec![f.result.report_dir.join("flight.tlog")],
            ..Default::default()
        },
    )
    .unwrap();
    eprintln!("mxd report on real ArduCopter's tlog: {}", report.summary);
    map_has_the_flight(&out, f.result.waypoints_reached.len());
}

/// On a windy day with no forecast: the simulator blows 6 m/s from 056°,
/// a tailwind on the route's last leg home, so the landing mxd uploaded on
/// that leg is placed again in flight, into the wind the autopilot measures
/// (`sitl-plane-measured-wind.toml` trusts the estimate after 2 s of wall
/// time: the executor's clock is the wall's, the vehicles run faster).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_full_mission_through_wait_auto_with_a_pilot_lands_into_the_measured_wind() {
    let mut s = Scenario::new("full", SitlVehicle::Plane);
    s.config = Some(util::fixture("sitl-plane-measured-wind.toml"));
    s.vehicle_params = vec![
        ("SIM_WIND_SPD".to_string(), 6.0),
        ("SIM_WIND_DIR".to_string(), 56.0),
    ];
    let (sim, real) = both(&s, RealVehicle::ArduPlane).await;
    for f in [&sim, &real] {
        judge::landing_replanned_for_the_measured_wind(f);
        judge::full_mission_with_uploads(f, Variant::FixedWing, judge::PLANE_LANDING_RADIUS_M, 2);
        judge::never_armed_by_mxd(f);
        judge::landed_into_the_wind(f, 56.0, judge::PLANE_TOUCHDOWN_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_through_20_percent_frame_loss_each_way() {
    let mut s = Scenario::new("loss20", SitlVehicle::Copter);
    s.link_faults = Some(LinkFaults {
        loss_to_vehicle: 0.2,
        loss_from_vehicle: 0.2,
        seed: 7,
        outages: Vec::new(),
    });
    // mxd's waits are wall time: at the sim tests' 25x a lossy upload
    // hovers through minutes of battery. The same pace as the real one.
    s.sim_speedup = Some(SPEEDUP);
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        util::assert_completed(f);
        util::assert_sequence(f, Variant::Multirotor);
        util::assert_landed_disarmed_near_return(f, judge::COPTER_LANDING_RADIUS_M);
        judge::frames_were_dropped(f);
        assert!(f.uploads().len() <= 3, "{}", f.describe());
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_mid_flight_link_outage_pauses_and_resumes() {
    let mut s = Scenario::new("outage", SitlVehicle::Copter);
    s.config = Some(util::fixture("sitl-copter-link-outage.toml"));
    s.link_faults = Some(LinkFaults {
        loss_to_vehicle: 0.0,
        loss_from_vehicle: 0.0,
        seed: 1,
        outages: vec![ScriptedOutage {
            after_waypoint: 1,
            duration: Duration::from_secs(4),
        }],
    });
    s.sim_speedup = Some(SPEEDUP);
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        judge::outage_paused_and_resumed(f);
        util::assert_sequence(f, Variant::Multirotor);
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_pushed_out_of_the_inclusion_fence_returns_within_500_ms() {
    let mut s = Scenario::new("breach", SitlVehicle::Copter);
    s.sim_scenario = Some(util::scenario("test_push_out.toml"));
    s.push_out = Some(PushOut {
        when_current: 4,
        to: LatLon::new(-35.3593, 149.1667),
        alt_rel_m: 30.0,
    });
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    judge::breach_returned_within_500_ms(&sim, "sim");
    judge::breach_returned_within_500_ms(&real, "arducopter");
    judge::same_timeline(&sim, &real);
}

/// Pushed out of the fence, mxd's RTL obeyed, then a pilot at a second
/// ground station selects BRAKE (the simulated copter's RC pilot LOITER)
/// and holds it 10 s of wall time: mxd says so once by name and commands
/// nothing over the pilot, who then lands it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_taken_over_by_a_second_ground_station_after_a_breach_is_left_to_the_pilot() {
    let mut s = Scenario::new("takeover", SitlVehicle::Copter);
    s.sim_scenario = Some(util::scenario("test_push_out_takeover.toml"));
    s.sim_speedup = Some(SPEEDUP);
    s.push_out = Some(PushOut {
        when_current: 2,
        to: LatLon::new(-35.35957, 149.16688),
        alt_rel_m: 30.0,
    });
    s.takeover = Some(Takeover {
        mode: FlightMode::Other { custom_mode: 17 },
        hold: Duration::from_secs(10),
    });
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    let held = Duration::from_secs(9);
    judge::takeover_left_alone(&sim, AutopilotKind::ArduPilot, "LOITER", held);
    judge::takeover_left_alone(&real, AutopilotKind::ArduPilot, "BRAKE", held);
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_battery_returns_at_25_and_lands_at_15_percent() {
    let mut s = Scenario::new("battery", SitlVehicle::Copter);
    // 25 % left about two minutes into the mission at a hover's ~28 A.
    s.vehicle_params = vec![("BATT_CAPACITY".to_string(), 1200.0)];
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        judge::battery_ladder(f, 25, 15);
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_middle_waypoint_is_flown_then_the_route_resumes() {
    let mut s = Scenario::new("hint", SitlVehicle::Copter);
    let target = Location::new(-35.36236, 149.16870, 30.0, AltFrame::Relative);
    s.hints = vec![ScriptedHint {
        after_waypoint: 2,
        target,
    }];
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        judge::middle_waypoint_flown(f, target, judge::COPTER_LANDING_RADIUS_M);
        util::assert_sequence(f, Variant::Multirotor);
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_fence_too_big_for_the_autopilot_is_rejected_beyond_the_budget() {
    let mut s = Scenario::new("rejected", SitlVehicle::Copter);
    s.mission = Some(util::fixture("copter-survey-big-fence.json"));
    s.sim_scenario = Some(util::scenario("test_fence_no_space.toml"));
    // The default backup fence would refuse this at the BIT, on the ground
    // (real ArduCopter: "the backup fence's lists did not go up ... NoSpace").
    s.config = Some(util::fixture("sitl-copter-mxd-fence-only.toml"));
    s.watch_after_halt = Duration::from_secs(300);
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        judge::rejected_beyond_the_budget(f, "no space");
        judge::ended_down_after(f, FlightState::TakeOff);
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_pushed_out_of_the_inclusion_fence_returns_and_lands_by_its_sequence() {
    let mut s = Scenario::new("breach", SitlVehicle::Plane);
    // The pilot's arm and AUTO, then a drag east out of the fence between
    // waypoints 3 and 4.
    s.sim_scenario = Some(util::scenario("test_plane_push_out.toml"));
    s.push_out = Some(PushOut {
        when_current: 5,
        to: LatLon::new(-35.3578, 149.1825),
        alt_rel_m: 90.0,
    });
    let (sim, real) = both(&s, RealVehicle::ArduPlane).await;
    judge::breach_returned_within_500_ms(&sim, "sim plane");
    judge::breach_returned_within_500_ms(&real, "arduplane");
    for f in [&sim, &real] {
        assert!(
            !f.sent(|i| matches!(i, Intent::StartLanding)).is_empty(),
            "a plane's RTL is followed by its landing sequence\n{}",
            f.describe()
        );
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_battery_returns_at_25_and_lands_by_its_sequence() {
    let mut s = Scenario::new("battery", SitlVehicle::Plane);
    // Real ArduPlane cruises on about 5 A: 25 % left of 270 mAh about
    // half-way through the mission.
    s.vehicle_params = vec![("BATT_CAPACITY".to_string(), 270.0)];
    let (sim, real) = both(&s, RealVehicle::ArduPlane).await;
    for f in [&sim, &real] {
        judge::battery_ladder_fixed_wing(f, 25);
        judge::never_armed_by_mxd(f);
    }
    judge::same_timeline(&sim, &real);
}

/// A QGC plan with every item kind the executor flies or carries (spline,
/// loiter turns/time/to-altitude, ROI, mount and gimbal, camera, servo,
/// relay, conditions, set-home, a DO_JUMP loop, DO_LAND_START … NAV_LAND),
/// uploaded unchanged and verified against what ArduCopter stored; on the
/// way the operator adds a middle waypoint, which goes in as one more item
/// (a second verified upload), every planned item kept.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_every_planned_item_kind_and_takes_a_middle_waypoint_into_the_plan() {
    let mut s = Scenario::new("every-kind", SitlVehicle::Copter);
    s.mission = Some(util::plan_fixture("qgc-every-kind.plan"));
    let target = Location::new(-35.36180, 149.16760, 25.0, AltFrame::Relative);
    s.hints = vec![ScriptedHint {
        after_waypoint: 4,
        target,
    }];
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        util::flew_the_plan_with_a_middle_waypoint(
            f,
            Variant::Multirotor,
            judge::COPTER_LANDING_RADIUS_M,
            target,
        );
    }
    judge::same_timeline(&sim, &real);
}

/// A QGC structure scan, which QGC saves without its items: mxd builds
/// them as QGC does (the camera pointed with DO_SET_ROI_LOCATION, as
/// ArduPilot refuses QGC's DO_SET_ROI_WPNEXT_OFFSET), ArduCopter stores
/// them as uploaded and flies two orbits round the building, and the plan
/// ends with the copter's own RTL.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_a_qgc_structure_scan_round_the_building_and_home() {
    let mut s = Scenario::new("structure", SitlVehicle::Copter);
    s.mission = Some(util::plan_fixture("qgc-structure-scan.plan"));
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        util::flew_a_structure_scan(f);
    }
    judge::same_timeline(&sim, &real);
}

/// A QGC survey (its generated transects and camera triggers) flown by
/// ArduPlane to the plan's own landing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_flies_a_qgc_survey_to_its_own_landing() {
    let mut s = Scenario::new("survey", SitlVehicle::Plane);
    s.mission = Some(util::plan_fixture("qgc-survey.plan"));
    let (sim, real) = both(&s, RealVehicle::ArduPlane).await;
    for f in [&sim, &real] {
        util::flew_the_plan(f, Variant::FixedWing, judge::PLANNED_PLANE_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

/// Every pass-through kind, with params a packed command cannot hold
/// (fractions, values in params it drops), uploaded to the vehicle on its
/// own: the read-back must be what the storage model (`stored.rs`) says
/// ArduPilot keeps, on the simulated vehicle and on real ArduCopter and
/// ArduPlane alike; and DO_SET_ROI_WPNEXT_OFFSET, which PX4 takes, refused
/// by all of them as unsupported.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_pass_through_kind_is_stored_as_the_storage_model_says() {
    use mxd_core::mission::PlanItem;
    use mxd_core::mission::item::MissionItem;
    use mxd_link::{ConnectionSpec, Link, LinkConfig};
    use mxd_sitl::{Endpoint, Profile, SimConfig};

    let home = LatLon::new(-35.363261, 149.16523);
    let near = home.destination(0.0, 80.0);
    let located = |command: u16, p: [f64; 4], alt: f64| MissionItem {
        command,
        frame: 3,
        params: [p[0], p[1], p[2], p[3], near.lat_deg, near.lon_deg, alt],
        autocontinue: true,
    };
    let plain = |command: u16, p: [f64; 7]| MissionItem {
        command,
        frame: 2,
        params: p,
        autocontinue: true,
    };
    let items = vec![
        located(16, [0.0, 0.0, 0.0, 0.0], 30.0),
        plain(178, [1.0, 7.5, 40.7, 3.0, 0.0, 0.0, 0.0]),
        located(201, [2.5, 4.0, 5.0, 6.0], 12.34),
        located(195, [1.0, 2.0, 3.0, 4.0], 5.0),
        plain(197, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(205, [-45.5, 10.25, 90.75, 3.0, 0.0, 0.0, 2.0]),
        plain(1000, [-30.5, 45.25, 1.5, 2.5, 0.0, 0.0, 0.0]),
        plain(206, [25.5, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        plain(202, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),
        plain(203, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0]),
        plain(2000, [0.0, 2.5, 5.0, 0.0, 0.0, 0.0, 0.0]),
        plain(2001, [0.0; 7]),
        plain(2500, [0.0; 7]),
        plain(2501, [0.0; 7]),
        plain(183, [9.0, 1500.0, 7.0, 8.0, 0.0, 0.0, 0.0]),
        plain(184, [9.0, 1500.0, 3.0, 2.5, 0.0, 0.0, 0.0]),
        plain(181, [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(182, [1.0, 3.0, 2.5, 0.0, 0.0, 0.0, 0.0]),
        plain(112, [3.5, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0]),
        plain(114, [20.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(115, [90.0, 20.0, 1.0, 0.0, 0.0, 0.0, 0.0]),
        MissionItem {
            command: 179,
            frame: 0,
            params: [0.0, 0.0, 0.0, 0.0, home.lat_deg, home.lon_deg, 584.0],
            autocontinue: true,
        },
        plain(207, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(208, [0.0; 7]),
        plain(211, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(215, [5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        plain(216, [0.0; 7]),
        plain(222, [10.0, 5.0, 100.0, 200.0, 0.0, 0.0, 0.0]),
        plain(223, [1.0, 0.0, 5.5, 0.0, 0.0, 0.0, 0.0]),
        plain(189, [0.0; 7]),
        // DO items as a Mission Planner file gives them, in frames 0 and 3
        // (mxd sends them in frame MISSION; ArduPilot hands them back in 0).
        MissionItem {
            frame: 0,
            ..plain(178, [1.0, 15.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        },
        MissionItem {
            frame: 3,
            ..plain(178, [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        },
        MissionItem {
            frame: 3,
            ..plain(115, [90.0, 20.0, 1.0, 0.0, 0.0, 0.0, 0.0])
        },
        located(21, [0.0; 4], 0.0),
    ];
    let as_plan = |items: Vec<MissionItem>| mxd_core::mission::MissionPlan {
        items: items
            .into_iter()
            .map(|item| PlanItem::Planned {
                waypoint_id: None,
                item,
            })
            .collect(),
        fences: Vec::new(),
        rally: Vec::new(),
    };
    let plan = as_plan(items);
    let roi_offset = as_plan(vec![
        located(16, [0.0; 4], 20.0),
        plain(196, [0.0, 0.0, 0.0, 0.0, -30.0, 0.0, 90.0]),
        located(16, [0.0; 4], 20.0),
    ]);
    let upload = |connection: String, who: String| {
        let plan = plan.clone();
        let roi_offset = roi_offset.clone();
        async move {
            let spec = ConnectionSpec::parse(&connection).expect("spec");
            let (link, _events) = Link::connect(&spec, LinkConfig::default())
                .await
                .expect("link opens");
            let exchange = async {
                link.link_state()
                    .wait_for(|s| s.up)
                    .await
                    .expect("link state");
                // A booting ArduPilot answers NO_SPACE until its storage is
                // up; a position fix comes well after that.
                link.telemetry()
                    .wait_for(|t| t.position.is_some())
                    .await
                    .expect("telemetry");
                link.upload_plan(&plan).await
            };
            let report = tokio::time::timeout(Duration::from_secs(120), exchange)
                .await
                .unwrap_or_else(|_| panic!("{who}: no upload within 120 s"));
            let report = report.unwrap_or_else(|e| panic!("{who}: {e}"));
            assert!(report.verified, "{who}");
            // QGC's structure scan points the camera with
            // DO_SET_ROI_WPNEXT_OFFSET; ArduPilot does not store it, which
            // is why mxd builds ArduPilot's scans with DO_SET_ROI_LOCATION.
            let refused = link.upload_plan(&roi_offset).await;
            link.shutdown().await;
            match refused {
                Err(e) => assert!(
                    e.to_string().ends_with("MISSION_ACK Unsupported"),
                    "{who}: DO_SET_ROI_WPNEXT_OFFSET refused, but not as unsupported: {e}"
                ),
                Ok(r) => panic!("{who}: DO_SET_ROI_WPNEXT_OFFSET was stored: {r:?}"),
            }
        }
    };
    for (profile, real) in [
        (Profile::ArduCopter, RealVehicle::ArduCopter),
        (Profile::ArduPlane, RealVehicle::ArduPlane),
    ] {
        let sim = mxd_sitl::spawn(
            SimConfig::fast(profile),
            Endpoint::UdpIn("127.0.0.1:0".parse().unwrap()),
        )
        .await
        .expect("sim spawns");
        let sitl = autopilots::RealSitl::start(real, SPEEDUP);
        tokio::join!(
            upload(
                format!("udpout:{}", sim.local_addr()),
                format!("sim {profile:?}")
            ),
            upload(sitl.connection(), format!("{real:?}")),
        );
        sim.stop().await.expect("sim stops");
        drop(sitl);
    }
}

/// QGroundControl's own ArduPilot SITL test plans (`test/plans/`), unchanged:
/// terrain-relative items flown with the ground declared flat (mxd serves
/// ArduPilot's terrain requests), no fence (the scripted operator accepts
/// the DEGRADED BIT), a battery for their 20-odd km.
fn qgc_sitl_scenario(vehicle: SitlVehicle) -> Scenario {
    let (name, config, plan) = match vehicle {
        SitlVehicle::Plane => (
            "qgc-sitl",
            "sitl-plane-flat-terrain.toml",
            "ArduPilotSITL-ArduPlane.plan",
        ),
        _ => (
            "qgc-sitl",
            "sitl-copter-flat-terrain.toml",
            "ArduPilotSITL-ArduCopter.plan",
        ),
    };
    let mut s = Scenario::new(name, vehicle);
    s.config = Some(util::fixture(config));
    s.mission = Some(util::plan_fixture(&format!("qgc-upstream/{plan}")));
    s.acknowledge_degraded = true;
    s.vehicle_params = vec![
        ("BATT_CAPACITY".to_string(), 60_000.0),
        ("SIM_BATT_CAP_AH".to_string(), 60.0),
    ];
    s.real_timeout = Some(Duration::from_secs(900));
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "5-10 minutes of real SITL: `just test-ardupilot-qgc` flies it (outside CI's 30-minute budget)"]
async fn copter_flies_qgroundcontrols_own_sitl_test_plan() {
    let s = qgc_sitl_scenario(SitlVehicle::Copter);
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        util::flew_the_plan(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "5-10 minutes of real SITL: `just test-ardupilot-qgc` flies it (outside CI's 30-minute budget)"]
async fn plane_flies_qgroundcontrols_own_sitl_test_plan() {
    let s = qgc_sitl_scenario(SitlVehicle::Plane);
    let (sim, real) = both(&s, RealVehicle::ArduPlane).await;
    for f in [&sim, &real] {
        util::flew_the_plan(f, Variant::FixedWing, 300.0);
    }
    judge::same_timeline(&sim, &real);
}

/// ArduPilot's own autotest mission for DO_CHANGE_SPEED
/// (`tests/fixtures/missions/ardupilot-autotest-do-change-speed.waypoints`,
/// a Mission Planner file read by mxd's `.waypoints` importer) with an
/// inclusion fence round it, as a `.plan` the runner loads. Its DO items are
/// in frames 3 and 0 (ArduCopter hands them back in frame 0, which once
/// aborted the upload after take-off): the mission as imported keeps them.
fn do_change_speed_autotest_plan(test: &str) -> std::path::PathBuf {
    use mxd_core::mission::{Fence, FenceKind, FenceShape, MissionLimits};
    let path = util::fixture("missions/ardupilot-autotest-do-change-speed.waypoints");
    let text = std::fs::read_to_string(&path).expect("the autotest mission");
    let mut mission = mxd_core::mission::import_waypoints(&text, test, &MissionLimits::default())
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let frames: Vec<(u16, u8)> = mission.items.iter().map(|i| (i.command, i.frame)).collect();
    assert_eq!(
        frames,
        [
            (22, 3),
            (178, 3),
            (16, 3),
            (178, 0),
            (16, 3),
            (178, 0),
            (16, 3),
            (178, 0),
            (16, 3),
            (20, 0)
        ],
        "the autotest mission as ArduPilot's file has it"
    );
    let corner = |lat_deg: f64, lon_deg: f64| LatLon::new(lat_deg, lon_deg);
    mission.fences = vec![Fence {
        kind: FenceKind::Inclusion,
        shape: FenceShape::Polygon {
            vertices: vec![
                corner(-35.3660, 149.1625),
                corner(-35.3660, 149.1715),
                corner(-35.3585, 149.1715),
                corner(-35.3585, 149.1625),
            ],
        },
    }];
    let dir = util::report_dir(&format!("{test}-plan"));
    std::fs::create_dir_all(&dir).expect("plan folder");
    let plan = dir.join("do-change-speed.plan");
    std::fs::write(&plan, mxd_core::mission::export_plan(&mission)).expect("plan written");
    plan
}

/// ArduPilot's DO_CHANGE_SPEED autotest mission, fenced, flown to DONE on
/// real ArduCopter and the simulated vehicle: the upload verifies although
/// ArduCopter keeps its DO items in frame 0, and every waypoint is reached.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_ardupilots_do_change_speed_autotest_mission_inside_a_fence() {
    let mut s = Scenario::new("do-change-speed", SitlVehicle::Copter);
    s.mission = Some(do_change_speed_autotest_plan("do-change-speed"));
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        util::flew_the_plan(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

/// The rally-point mission of `px4.rs` for ArduCopter
/// (`tests/fixtures/missions/qgc-copter-rally-rtl.plan`: an inclusion fence,
/// a rally point, five waypoints, a final RETURN_TO_LAUNCH): the rally point
/// goes up in frame 3, ArduCopter's RTL takes it as the nearest return
/// point and lands there, inside the fence, on the real autopilot and the
/// simulated vehicle alike.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_mission_ending_in_rtl_with_a_rally_point_lands_at_it_inside_the_fence() {
    use mxd_core::geofence::FenceSet;

    let mut s = Scenario::new("rally-rtl", SitlVehicle::Copter);
    s.mission = Some(util::fixture("missions/qgc-copter-rally-rtl.plan"));
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    let rally = LatLon::new(-35.3622, 149.1678);
    for f in [&sim, &real] {
        let mission = f.mission();
        assert!(mission.return_point.lat_lon().distance_m(&rally) < 0.5);
        util::flew_the_plan(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
        let fences = FenceSet::new(&mission.fences);
        let outside = util::tlog(f)
            .into_iter()
            .filter_map(|l| match l.msg {
                mavlink::dialects::ardupilotmega::MavMessage::GLOBAL_POSITION_INT(p)
                    if l.compid == 1 && p.lat != 0 =>
                {
                    Some(LatLon::new(f64::from(p.lat) / 1e7, f64::from(p.lon) / 1e7))
                }
                _ => None,
            })
            .find(|p| fences.check_point(*p).is_err());
        assert_eq!(outside, None, "left the fence\n{}", f.describe());
    }
    judge::same_timeline(&sim, &real);
}

/// Two chaos seeds on real ArduCopter and two on ArduPlane
/// (`MXD_CHAOS_REAL_SEEDS`, default 1-2), each held to every safety rule.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chaos_seeds_on_real_arducopter_keep_every_safety_rule() {
    let seeds = chaos::seeds_from("MXD_CHAOS_REAL_SEEDS", "1-2");
    chaos_real::fly_real_seeds(RealVehicle::ArduCopter, SitlVehicle::Copter, &seeds).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn chaos_seeds_on_real_arduplane_keep_every_safety_rule() {
    let seeds = chaos::seeds_from("MXD_CHAOS_REAL_SEEDS", "1-2");
    chaos_real::fly_real_seeds(RealVehicle::ArduPlane, SitlVehicle::Plane, &seeds).await;
}

/// MAVLink 2 signing on real ArduCopter. A ground station on SERIAL0 (the
/// port ArduPilot takes unsigned frames on whatever the key, as it does a
/// board's USB) sets mxd's key with SETUP_SIGNING and goes; mxd then flies
/// the whole mission over SERIAL1, where ArduPilot takes only frames
/// signed with that key, with `link.signing_key_file` set. Every frame in
/// the tlog, both ways, is signed, and mxd refused nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_a_whole_mission_with_mavlink2_signing() {
    let (key_file, config) =
        util::signed_copter_config("signing-keys", "mxd signing test passphrase");

    let sitl = autopilots::RealSitl::start(RealVehicle::ArduCopter, SPEEDUP);
    let setup = autopilots::GroundStation::connect(&sitl.connection()).await;
    let key = mxd_link::signing::SigningKey::load(&key_file).expect("key");
    setup
        .link
        .setup_signing(&key)
        .await
        .expect("SETUP_SIGNING sent");
    // Its unsigned heartbeats would be routed to SERIAL1 (and refused
    // there). Closed at once, in a trial run, the key never took: the
    // autopilot went on unsigned and mxd's link never came up.
    tokio::time::sleep(Duration::from_secs(2)).await;
    setup.link.shutdown().await;
    drop(setup);

    let mut opts = util::options(SitlVehicle::Copter, "signing-copter-arducopter");
    opts.config = Some(config);
    opts.mission = Some(util::root().join("config/missions/copter-survey.json"));
    opts.connect = sitl.gcs_connection();
    opts.timeout = Duration::from_secs(480);
    let flown = util::fly(opts).await;
    eprintln!("real SITL log {}", sitl.log_path().display());
    judge::full_mission(&flown, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
    let (ours, autopilot) = util::assert_all_signed(&flown);
    eprintln!("signed frames in the tlog: {ours} mxd's, {autopilot} the autopilot's");
    assert!(ours > 100 && autopilot > 1000, "{ours} / {autopilot}");
    drop(sitl);
}
