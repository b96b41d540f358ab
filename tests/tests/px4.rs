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

use mxd::sitl::SitlVehicle;
use mxd_core::executor::Variant;

use autopilots::RealVehicle;
use scenarios::{Peer, Scenario, fly_on};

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
