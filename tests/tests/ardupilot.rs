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

use mxd::sitl::SitlVehicle;
use mxd_core::executor::Variant;

use autopilots::RealVehicle;
use scenarios::{Peer, Scenario, fly_on};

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
