//! Whole flights against real PX4 SITL (SIH quadrotor, from
//! `../shared/autopilots/px4`), each flown on the simulated vehicle's PX4
//! profile too and held to the same judgement and state timeline.
//!
//! Built only with `--features real-autopilots` (`just test-px4`); fails,
//! never skips, when the binary is missing. The index:

/// The sim harness: runner options, the wall bound, the assertions.
mod util;

/// Starting, numbering and killing real SITL; the ground station.
mod autopilots;

/// Scenarios flown on every peer.
mod scenarios;

/// The judgements shared by every peer.
mod judge;

use std::time::Duration;

use mxd::sitl::SitlVehicle;
use mxd_core::executor::Variant;
use mxd_core::position::LatLon;
use mxd_core::telemetry::{AutopilotKind, FlightMode};

use autopilots::{RealVehicle, SPEEDUP};
use scenarios::{Peer, PushOut, Scenario, Takeover, fly_on};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_full_mission() {
    let s = Scenario::new("full", SitlVehicle::Px4);
    let (sim, real) = tokio::join!(
        fly_on(&s, Peer::Sim),
        fly_on(&s, Peer::Real(RealVehicle::Px4))
    );
    for f in [&sim, &real] {
        judge::full_mission(f, Variant::Multirotor, judge::COPTER_LANDING_RADIUS_M);
    }
    judge::same_timeline(&sim, &real);
}

/// Pushed out of the fence by a second ground station (PX4's own fence set
/// to warn, GF_ACTION 1, so only mxd acts), mxd's RTL obeyed, then that
/// station selects HOLD for 10 s of wall time: mxd says so once by name and
/// commands nothing over it, and the station lands the vehicle.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_taken_over_in_hold_after_a_breach_is_left_to_the_pilot() {
    let mut s = Scenario::new("takeover", SitlVehicle::Px4);
    s.sim_scenario = Some(util::scenario("test_push_out_takeover.toml"));
    s.sim_speedup = Some(SPEEDUP);
    s.vehicle_params = vec![("GF_ACTION".to_string(), 1.0)];
    // PX4 takes DO_REPOSITION's altitude as AMSL whatever COMMAND_INT's
    // frame says (its receiver copies z and drops the frame): home is at
    // 584 m, so 30 m above it. The link sends it relative, as ArduPilot
    // reads it.
    s.push_out = Some(PushOut {
        when_current: 2,
        to: LatLon::new(-35.35957, 149.16688),
        alt_rel_m: 584.0 + 30.0,
    });
    s.takeover = Some(Takeover {
        mode: FlightMode::Loiter,
        hold: Duration::from_secs(10),
    });
    let (sim, real) = tokio::join!(
        fly_on(&s, Peer::Sim),
        fly_on(&s, Peer::Real(RealVehicle::Px4))
    );
    let held = Duration::from_secs(9);
    for f in [&sim, &real] {
        judge::takeover_left_alone(f, AutopilotKind::Px4, "HOLD", held);
    }
    judge::same_timeline(&sim, &real);
}
