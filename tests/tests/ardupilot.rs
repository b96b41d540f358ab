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

use std::time::Duration;

use mxd::sitl::{LinkFaults, ScriptedHint, ScriptedOutage, SitlVehicle};
use mxd_core::executor::{FlightState, Variant};
use mxd_core::intent::Intent;
use mxd_core::position::{AltFrame, LatLon, Location};

use autopilots::{RealVehicle, SPEEDUP};
use scenarios::{Peer, PushOut, Scenario, fly_on};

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
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plane_full_mission_through_wait_auto_with_a_pilot() {
    let s = Scenario::new("full", SitlVehicle::Plane);
    let (sim, real) = both(&s, RealVehicle::ArduPlane).await;
    for f in [&sim, &real] {
        judge::full_mission(f, Variant::FixedWing, judge::PLANE_LANDING_RADIUS_M);
        judge::never_armed_by_mxd(f);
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
        to: LatLon::new(-35.3585, 149.1667),
        alt_rel_m: 30.0,
    });
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    judge::breach_returned_within_500_ms(&sim, "sim");
    judge::breach_returned_within_500_ms(&real, "arducopter");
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
        to: LatLon::new(-35.3578, 149.1850),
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
/// uploaded unchanged: one upload, verified against what ArduCopter stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn copter_flies_every_planned_item_kind() {
    let mut s = Scenario::new("every-kind", SitlVehicle::Copter);
    s.mission = Some(util::plan_fixture("qgc-every-kind.plan"));
    let (sim, real) = both(&s, RealVehicle::ArduCopter).await;
    for f in [&sim, &real] {
        util::flew_the_plan(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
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
        util::flew_the_plan(f, Variant::FixedWing, judge::PLANE_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}
